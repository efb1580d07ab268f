"""docs/settings.md documents every setting, and the CLI restates no default (as datasette's docs tests do).

- every configuration dataclass of the package derives from :class:`dungeon.config.Config`, and
  every field of one is a :func:`~dungeon.config.setting` (with help) or a nested stage config;
- every setting of every Config subclass is in docs/settings.md, in its class's table, with its
  default, and the file is exactly what ``python scripts/settings_doc.py --write`` writes;
- every CLI option named like a config field (``--window`` ~ ``window_s``) has that field's default.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import re
import sys
from pathlib import Path

import pytest

from dungeon.config import Config, iter_settings

ROOT = Path(__file__).resolve().parents[2]
SETTINGS_DOC = ROOT / "docs" / "settings.md"
DOC = SETTINGS_DOC.read_text(encoding="utf-8")


def _load_generator():
    spec = importlib.util.spec_from_file_location("settings_doc", ROOT / "scripts" / "settings_doc.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["settings_doc"] = mod
    spec.loader.exec_module(mod)
    return mod


GEN = _load_generator()
CLASSES = GEN.config_classes()  # imports every module of the package
#: names that say "this holds settings"
CONFIG_NAME = re.compile(r"(Config|Params|Policy|Settings|Options)$")
#: unit suffixes a field adds to an option's name (--window -> window_s, --max-gap -> max_gap_s)
UNITS = ("s", "m", "db", "dbm", "deg", "px", "mb", "bytes", "ms", "hz", "days", "min", "m_s", "per_m")



def _blocks() -> dict[str, str]:
    """Class name -> its part of docs/settings.md (from its '`Name` (module)' line to the next)."""
    text = DOC
    starts = [(m.start(), m.group(1)) for m in re.finditer(r"^`(\w+)` \(dungeon\.[\w.]+\)", text, flags=re.M)]
    return {name: text[a: b] for (a, name), (b, _) in zip(starts, starts[1:] + [(len(text), "")])}


def test_the_package_has_configs():
    names = {c.__name__ for c in CLASSES}
    assert {"MapConfig", "SurveyOptions", "ServiceSettings", "DemoConfig", "ChangeParams"} <= names


def test_every_config_dataclass_derives_from_config():
    seen, bad = set(), []
    for name in GEN.import_all():
        for obj in vars(sys.modules[name]).values():
            if (isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == name
                    and CONFIG_NAME.search(obj.__name__) and obj not in seen):
                seen.add(obj)
                if not issubclass(obj, Config):
                    bad.append(f"{name}.{obj.__name__}")
    assert not bad, "one configuration convention (dungeon.config.Config): " + ", ".join(sorted(bad))


@pytest.mark.parametrize("cls", CLASSES, ids=[c.__name__ for c in CLASSES])
def test_every_field_is_a_setting(cls):
    missing = [f.name for f in dataclasses.fields(cls) if not f.metadata.get("help")]
    assert not missing, f"{cls.__name__}: fields without setting(..., help=...) or nested(): {missing}"
    # iter_settings must see through every nested stage config (dotted names)
    assert iter_settings(cls)


@pytest.mark.parametrize("cls", CLASSES, ids=[c.__name__ for c in CLASSES])
def test_every_setting_is_in_the_settings_doc(cls):
    blocks = _blocks()
    assert cls.__name__ in blocks, f"docs/settings.md has no table for {cls.__name__} ({cls.__module__})"
    block = blocks[cls.__name__]
    missing = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("nested") or GEN._is_config(f):
            want = f"| `{f.name}` | {GEN.nested_text(f)} |"
        else:
            want = f"| `{f.name}` | `{GEN.default_text(f)}` |"
        if want not in block:
            missing.append(want)
    assert not missing, (f"docs/settings.md, {cls.__name__}: missing or wrong rows {missing}; "
                         "run `python scripts/settings_doc.py --write`")


def test_the_settings_doc_is_up_to_date():
    """docs/settings.md is what the generator writes now (help texts and bounds included)."""
    assert DOC == GEN.document(), "docs/settings.md is out of date: run `python scripts/settings_doc.py --write`"


def _has_defaults(cls: type) -> bool:
    """Every field of a config class has a default (only then can an option restate one)."""
    return all(f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING  # type: ignore[misc]
               for f in dataclasses.fields(cls))


def _leaf_values(cfg: Config, prefix: str = ""):
    """(dotted name, value) of every setting of a config instance, nested stage configs expanded."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, Config):
            yield from _leaf_values(v, f"{prefix}{f.name}.")
        else:
            yield prefix + f.name, v


def _fields_of(classes) -> dict[str, list[tuple[str, object]]]:
    """Leaf setting name -> [(dotted owner, default)] of some config classes (nested values as composed)."""
    out: dict[str, list[tuple[str, object]]] = {}
    for cls in classes:
        if not _has_defaults(cls):  # a config with required fields: no default an option could restate
            continue
        for dotted, value in _leaf_values(cls()):  # building it must not fail: its defaults are valid
            out.setdefault(dotted.rsplit(".", 1)[-1], []).append((f"{cls.__name__}.{dotted}", value))
    return out


def _options():
    """(command, option, config classes its module names) for every option of every command."""
    from dungeon.cli import command_tree

    def walk(path, cmd):
        module = sys.modules.get(getattr(cmd.callback, "__module__", None) or "")
        source = Path(module.__file__).read_text(encoding="utf-8") if module else ""
        used = [c for c in CLASSES if re.search(rf"\b{c.__name__}\b", source)]
        for p in cmd.params:
            if p.param_type_name == "option" and p.opts[0].startswith("--") and p.name not in ("help", "json_out"):
                yield " ".join(path), p, used
        for name, sub in sorted(getattr(cmd, "commands", {}).items()):
            yield from walk((*path, name), sub)

    return list(walk((), command_tree()))


def test_cli_defaults_come_from_the_configs():
    """An option of a command whose module uses a config, named like one of its settings, has its default."""
    bad, checked = [], 0
    for command, p, used in _options():
        default = p.default
        if default is None or callable(default) or not used:
            continue
        fields = _fields_of(used)
        names = {p.name, p.opts[0].lstrip("-").split("/")[0].replace("-", "_")}
        cands = [(owner, d) for n in names for u in ("",) + tuple("_" + x for x in UNITS)
                 for owner, d in fields.get(n + u, [])]
        if not cands:
            continue
        checked += 1
        values = [d for _, d in cands] + [",".join(map(str, d)) for _, d in cands if isinstance(d, tuple)]
        if default not in values:
            bad.append(f"dungeon {command} {p.opts[0]}={default!r} but " + ", ".join(f"{o}={d!r}" for o, d in cands))
    assert checked >= 10
    assert not bad, "CLI defaults restated by hand and out of step with the configs:\n" + "\n".join(bad)
