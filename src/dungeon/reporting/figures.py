"""The site report's figures (matplotlib, PNG): every plan figure drawn in plan metres on the same plan.

Each function draws one figure into ``path`` and returns it. Site positions go through the plan's
world-to-pixel transform (:mod:`dungeon.planframe`), so what the figures show is where the map page
draws the same positions.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dungeon.labels import floor_label
from dungeon.reporting.model import AlignmentOverlay, Coverage, MappingDiagnostics, Table1Row

DPI = 110


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: Path) -> Path:
    """Write ``fig`` to ``path`` atomically (PNG) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=DPI, bbox_inches="tight")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
        _plt().close(fig)
    return path


class PlanView:
    """Site positions in plan metres, and the plan itself as the figures' background."""

    def __init__(self, plan: Any | None, floor: int | None = None) -> None:
        self.plan = plan  # dungeon.mapping.floorplan.FloorPlan or None
        self.floor = floor  # the site's floor number shown (None / -1: no number in the source)

    @property
    def turned(self) -> bool:
        """Whether plan metres differ from site metres."""
        return self.plan is not None and abs(self.plan.rotation_deg) > 0

    def xy(self, site_xy: np.ndarray) -> np.ndarray:
        """Site (x, y) (N, 2) -> plan metres (N, 2)."""
        p = np.asarray(site_xy, float).reshape(-1, np.shape(site_xy)[-1] if np.size(site_xy) else 2)[:, :2]
        return p if self.plan is None else self.plan.to_plan(p)

    def axes(self, figsize_w: float = 8.0, title: str = "") -> tuple[Any, Any]:
        """A figure with the plan drawn (walls dark, seen floor light grey), axes in metres."""
        plt = _plt()
        h = 6.0
        if self.plan is not None:
            left, right, bottom, top = self.plan.extent_m()
            h = float(np.clip(figsize_w * (top - bottom) / max(right - left, 1e-6), 3.0, 11.0))
        fig, ax = plt.subplots(figsize=(figsize_w, h))
        if self.plan is not None:
            rgb = np.ones(self.plan.shape + (3,))
            if self.plan.seen is not None:
                rgb[self.plan.seen] = 0.92
            from scipy import ndimage

            rgb[ndimage.binary_dilation(self.plan.occupancy)] = 0.1  # a pixel wider: walls visible at page scale
            ax.imshow(rgb, extent=self.plan.extent_m(), origin="upper", interpolation="nearest", zorder=0)
        ax.set_aspect("equal")
        ax.set_xlabel("plan x (m)" if self.turned else "x (m)")
        ax.set_ylabel("plan y (m)" if self.turned else "y (m)")
        ax.grid(alpha=0.25, lw=0.5)
        label = floor_label(self.floor)
        ax.set_title(f"{title} — {label}" if title else label, fontsize=10)
        return fig, ax


def _legend_outside(ax: Any, below: bool = False) -> None:
    """The legend beside (or below) the axes, never over the data."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if below:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=8, frameon=False, ncol=min(3, len(handles)))
    else:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False, borderaxespad=0)


def plot_cdf(rows: Sequence[Table1Row], path: Path) -> Path:
    """CDF of the 3-D error: one colour per day, the default localizer solid, the paper's 1-NN dashed."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.0, 4.2))
    groups = list(dict.fromkeys(r.group for r in rows))
    colours = plt.get_cmap("tab10")
    top = 1.0
    for gi, g in enumerate(groups):
        for r in (r for r in rows if r.group == g):
            e = np.sort(r.errors_3d[np.isfinite(r.errors_3d)])
            if not len(e):
                continue
            top = max(top, float(np.percentile(e, 98)))
            style = "-" if r.localizer == "default" else "--"
            ax.step(np.concatenate([[0.0], e]), np.arange(len(e) + 1) / len(e), where="post", ls=style,
                    color=colours(gi % 10), lw=1.8 if style == "-" else 1.3, label=f"{g}: {r.localizer}")
    ax.set_xlim(0, top * 1.05)
    ax.set_ylim(0, 1)
    ax.set_xlabel("3-D error (m)")
    ax.set_ylabel("fraction of queries")
    ax.grid(alpha=0.3)
    ax.set_title("Localization error by day (solid: default localizer, dashed: the paper's 1-NN)", fontsize=10)
    _legend_outside(ax)
    return save(fig, path)


def plot_coverage(view: PlanView, cov: Coverage, path: Path, holes: np.ndarray | None = None,
                  track: np.ndarray | None = None) -> Path:
    """Fingerprints coloured by the APs they heard, the survey trajectory and the coverage holes."""
    fig, ax = view.axes(title="Coverage: fingerprints by APs heard")
    if holes is not None and holes.any() and view.plan is not None:
        rgba = np.zeros(holes.shape + (4,))
        rgba[holes] = (0.85, 0.1, 0.1, 0.35)
        ax.imshow(rgba, extent=view.plan.extent_m(), origin="upper", interpolation="nearest", zorder=1)
        ax.plot([], [], "s", color=(0.85, 0.1, 0.1, 0.5), label=f"hole (> {cov.hole_radius_m:g} m from a fingerprint)")
    if track is not None and len(track):
        t = view.xy(track)
        ax.plot(t[:, 0], t[:, 1], "-", color="tab:blue", lw=0.7, alpha=0.6, label="survey trajectory", zorder=2)
    p = view.xy(cov.positions)
    sc = ax.scatter(p[:, 0], p[:, 1], c=cov.aps_heard, cmap="viridis", s=14, edgecolors="k", linewidths=0.3,
                    zorder=3, label="fingerprint")
    fig.colorbar(sc, ax=ax, label="APs heard", shrink=0.7, pad=0.02)
    _legend_outside(ax, below=True)
    return save(fig, path)


def plot_mapping(view: PlanView, m: MappingDiagnostics, path: Path) -> Path:
    """Trajectory as recorded vs drift-corrected, loop closures kept / refused, detected breaks."""
    kept = sum(lp.kept for lp in m.loops)
    nb = len(m.breaks)
    fig, ax = view.axes(title=f"Mapping of survey {m.survey}: {kept} of {len(m.loops)} loops kept, "
                              f"{nb} break{'' if nb == 1 else 's'}")
    raw, cor = view.xy(m.raw_xy), view.xy(m.corrected_xy)
    ax.plot(raw[:, 0], raw[:, 1], "--", color="tab:orange", lw=1.0, label="recorded (ARKit)", zorder=2)
    ax.plot(cor[:, 0], cor[:, 1], "-", color="tab:blue", lw=1.2, label="drift-corrected", zorder=3)
    for lp in m.loops:
        ab = view.xy(np.array([lp.a, lp.b]))
        ax.plot(ab[:, 0], ab[:, 1], "-" if lp.kept else ":", color="tab:green" if lp.kept else "tab:red",
                lw=1.6 if lp.kept else 1.0, alpha=0.9, zorder=4)
    ax.plot([], [], "-", color="tab:green", label="loop kept")
    ax.plot([], [], ":", color="tab:red", label="loop refused")
    for b in m.breaks:
        q = view.xy(np.array([b.at]))[0]
        ax.plot(q[0], q[1], "X", ms=9, color="k" if b.kept else "0.6", zorder=5)
    if m.breaks:
        ax.plot([], [], "X", color="k", ls="", label="break (jump / tracking lost)")
    _legend_outside(ax)
    return save(fig, path)


def plot_alignment(view: PlanView, a: AlignmentOverlay, path: Path) -> Path:
    """A later survey's cloud (wall band) over the site plan, through its estimated alignment."""
    fit = "?" if a.fitness is None else f"{a.fitness:.2f}"
    rmse = "" if a.rmse_m is None else f", RMSE {a.rmse_m:.2f} m"
    fig, ax = view.axes(title=f"Survey {a.survey} aligned: fitness {fit}{rmse}")
    if len(a.points_xy):
        p = view.xy(a.points_xy)
        ax.scatter(p[:, 0], p[:, 1], s=2.0, c="magenta", alpha=0.7, lw=0, zorder=2,
                   label=f"survey {a.survey} cloud (wall band)")
    if len(a.trajectory_xy):
        t = view.xy(a.trajectory_xy)
        ax.plot(t[:, 0], t[:, 1], "-", color="tab:blue", lw=1.2, alpha=0.9, zorder=2.5,
                label=f"survey {a.survey} trajectory (stored, site frame)")
    if len(a.fingerprints_xy):
        f = view.xy(a.fingerprints_xy)
        ax.scatter(f[:, 0], f[:, 1], s=10, c="tab:orange", edgecolors="k", linewidths=0.3, zorder=3,
                   label=f"survey {a.survey} fingerprints")
    _legend_outside(ax)
    return save(fig, path)
