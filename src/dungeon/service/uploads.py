"""Maintainer uploads: a survey's recordings or a fingerprint table into a site, atomically.

Every import runs in one store transaction: if reading, pairing or storing fails, the site file is
exactly as before (a new site file is removed again).
"""

from __future__ import annotations

import shutil
import stat
import zipfile
from pathlib import Path, PurePosixPath
from typing import Any

from dungeon.errors import DungeonError, InputError

TABLE_FORMATS = ("dungeon-csv", "uji", "ms-trace")
MAX_ZIP_MEMBERS = 10_000


def safe_extract(zip_path: Path, dest: Path, max_bytes: int) -> Path:
    """Extract a zip into ``dest`` refusing absolute paths, '..', links and zip bombs."""
    try:
        zf = zipfile.ZipFile(zip_path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise InputError(f"not a zip file: {exc}", field="multiscan") from None
    with zf:
        infos = zf.infolist()
        if len(infos) > MAX_ZIP_MEMBERS:
            raise InputError(f"zip has {len(infos)} members: at most {MAX_ZIP_MEMBERS}", field="multiscan")
        total = 0
        for info in infos:
            name = PurePosixPath(info.filename.replace("\\", "/"))
            if name.is_absolute() or ".." in name.parts or (info.external_attr >> 16) & 0o170000 == stat.S_IFLNK:
                raise InputError(f"zip member {info.filename!r} is unsafe (absolute, '..' or a link)", field="multiscan")
            total += info.file_size
            if total > max_bytes:
                raise InputError(f"zip expands beyond {max_bytes} bytes", field="multiscan")
        try:
            zf.extractall(dest)
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise InputError(f"corrupt zip: {exc}", field="multiscan") from None
    return dest


def find_recording(root: Path) -> Path:
    """The folder under ``root`` holding a LiDAR recording of any app (MultiScan, 3D Scanner App, Stray Scanner)."""
    from dungeon.recordings.lidar import guess_lidar_format

    for folder in [root, *sorted(p for p in root.rglob("*") if p.is_dir() and "__MACOSX" not in p.parts)]:
        try:
            guess_lidar_format(folder)
        except InputError:
            continue
        return folder
    raise InputError("the zip holds no LiDAR recording (a MultiScan <id>.json + <id>.jsonl, a 3D Scanner App "
                     "export with frame_NNNNN.json, or a Stray Scanner dataset with odometry.csv)", field="multiscan")


def import_table(data_dir: Path, site: str, path: Path, fmt: str, *, tz: str | None = None,
                 name: str = "") -> dict[str, Any]:
    """Store an uploaded fingerprint table (site frame) through the ingest library (`dungeon import`)."""
    from dungeon.survey.ingest import import_table as ingest_import

    if fmt not in TABLE_FORMATS:
        raise InputError(f"format {fmt!r} is not a single-file fingerprint table: expected one of "
                         f"{', '.join(TABLE_FORMATS)}", field="format")
    try:
        res = ingest_import(path, fmt, data_dir, site, tz=tz if fmt == "dungeon-csv" else None, name=name or None)
    except DungeonError:
        raise
    except (ValueError, KeyError, IndexError, TypeError, OSError, EOFError, UnicodeDecodeError) as exc:
        raise InputError(f"table could not be imported: {type(exc).__name__}: {exc}", path=path.name) from None
    out = res.as_dict()
    return {"survey_id": res.survey_ids[0] if len(res.survey_ids) == 1 else None, **out}


def ingest_recordings(data_dir: Path, site: str, wifi: Path, multiscan_zip: Path, *, tz: str,
                      work: Path, max_bytes: int, name: str = "", lidar_start: str = "") -> dict[str, Any]:
    """A WiFi CSV + a zipped LiDAR recording folder (any app) -> a survey, through the ingest library
    (`dungeon ingest`); ``lidar_start`` as `--lidar-start` for an app that records no date.

    The first survey of a site defines the site frame and is published at once; a later one is
    stored in its own frame (``frame='own'``) and waits for `dungeon align`.
    """
    from dungeon.survey.clock import parse_start
    from dungeon.workflows.surveys import ingest_survey

    start = parse_start(lidar_start, tz) if lidar_start.strip() else None
    folder = find_recording(safe_extract(multiscan_zip, work / "multiscan", max_bytes))
    try:
        res = ingest_survey(wifi, folder, data_dir, site, tz=tz, name=name or None, lidar_start=start)
    except DungeonError:
        raise
    except (ValueError, KeyError, IndexError, TypeError, OSError, EOFError, UnicodeDecodeError) as exc:
        raise InputError(f"survey could not be ingested: {type(exc).__name__}: {exc}") from None
    out = res.as_dict()
    if res.frame != "site":
        out["next"] = "run `dungeon align` to express it in the site frame, then publish"
    return {"survey_id": res.survey_ids[0], **out}


def save_upload(src: Any, dest_dir: Path, filename: str | None, field: str, max_bytes: int) -> Path:
    """Copy an uploaded file object to ``dest_dir`` under a sanitised name; refuse empty or huge files."""
    safe = PurePosixPath((filename or field).replace("\\", "/")).name or field
    safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in safe)[:120] or field
    out = dest_dir / safe
    n = 0
    with open(out, "wb") as fh:
        while chunk := src.read(1 << 20):
            n += len(chunk)
            if n > max_bytes:
                raise InputError(f"uploaded file is larger than {max_bytes} bytes", field=field)
            fh.write(chunk)
    if n == 0:
        raise InputError("uploaded file is empty", field=field)
    return out


def rebuild(data_dir: Path, site: str, surveys: list[int] | None, note: str, merge: int | None = None) -> dict[str, Any]:
    """Publish a new version from whole surveys (default: every survey in the site frame), or merge one."""
    from dungeon.workflows.surveys import publish_surveys

    return publish_surveys(data_dir, site, surveys, note, merge).as_dict()


def cleanup(path: Path) -> None:
    """Remove a temporary folder."""
    shutil.rmtree(path, ignore_errors=True)
