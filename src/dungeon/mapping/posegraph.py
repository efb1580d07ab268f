"""The pose graph of a survey's fragments: the drift model, the loop verdicts, the optimization.

* Odometry edges join consecutive fragments with their reported relative pose, weighted by a
  drift model (ICP between windows built from the same drifting poses would be tautological and
  would drown the loop edges). Where the recording breaks (a relocalization jump, lost
  tracking: :mod:`dungeon.mapping.breaks`) the edge carries the pose with the jump removed and
  only a weak information, so loops and bridge registrations decide how the pieces join.
* The drift model's level is fitted to the loops (``drift_level``: one factor for yaw, one for
  the horizontal shift): mild and harsh drift are both explained without retuning (loops that a
  stiff model calls impossible come back once the loops themselves show the drift is larger).
* Verified loops then pass robustness checks before they may move anything (see
  :func:`optimize`): the drift prior, pairwise agreement (loops of the same revisit must close
  their cycle), Open3D's robust pruning pass, and a batch solve that drops the worst violated
  loop and re-solves. When the reported poses already satisfy the kept loops within their
  noise, they are returned unchanged. Every loop gets a :class:`LoopVerdict`; inputs are never
  modified.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from dungeon.config import Config, setting
from dungeon.mapping import loopcheck as lc
from dungeon.mapping.registration import PairResult
from dungeon.mapping.rigid import error_vector, invert


@dataclass(frozen=True)
class GraphConfig(Config):
    """The drift model, loop verification and optimization of the pose graph."""

    drift_fraction: float = setting(0.02, help="odometry translation error per metre walked (1 sigma)", gt=0)
    drift_yaw_deg_per_min: float = setting(1.5, help="odometry yaw error per minute (deg, 1 sigma)", gt=0)
    drift_yaw_floor_deg: float = setting(0.05, help="yaw error of any odometry edge (deg)", ge=0)
    drift_tilt_deg: float = setting(0.2, help="tilt error of an odometry edge (deg; gravity is observed)", gt=0)
    drift_floor_m: float = setting(0.02, help="translation error of any odometry edge (m)", gt=0)
    yaw_lever: float = setting(0.5, help="lateral error from the yaw error, as a share of the distance walked",
                               ge=0)
    vertical_share: float = setting(0.25, help="height error as a share of the horizontal one", gt=0)
    drift_scale_min: float = setting(1.0, help="the fitted drift level may fall to this factor ...", gt=0)
    drift_scale_max: float = setting(4.0, help="... or rise to this factor of the model above", gt=0)
    drift_fit_rounds: int = setting(3, help="rounds of fitting the drift level and re-checking the loops", ge=1)
    break_sigma_m: float = setting(0.5, help="translation error of an edge across an unbridged break (m)", gt=0)
    break_sigma_deg: float = setting(3.0, help="yaw error of an edge across an unbridged break (deg)", gt=0)
    prior_floor_m: float = setting(1.0, help="registration prior: at least this sigma (m) ...", gt=0)
    gate_sigmas: float = setting(3.0, help="a loop's correction beyond this many prior sigmas is an alias", gt=0)
    max_odometry_sigmas: float = setting(3.0, help="a solve bending an odometry edge beyond this is refused", gt=0)
    preference_loop_closure: float = setting(2.0, help="Open3D: weight of loop edges against odometry", gt=0)
    edge_prune_threshold: float = setting(0.25, help="Open3D: line-process prune threshold", gt=0, lt=1)
    max_correspondence_m: float = setting(0.15, help="Open3D: correspondence distance of the optimization (m)",
                                          gt=0)
    loop_sigma_m: float = setting(0.15, help="floor of a loop's 1-sigma error (fragments bent by drift, m)", gt=0)
    loop_sigma_deg: float = setting(0.5, help="... and of its rotation error (deg)", gt=0)
    consistency_chi2: float = setting(16.8, help="pairwise cycle test of loops far apart (6 dof, 99 %)", gt=0)
    residual_chi2: float = setting(12.6, help="a loop left violated beyond this after the solve is dropped", gt=0)
    keep_raw_chi2: float = setting(2.0, help="mean loop chi2 of the reported poses below which they are kept",
                                   ge=0)
    revisit_steps: int = setting(2, help="loops this close on both sides belong to the same revisit", ge=0)
    agree_m: float = setting(0.35, help="... and must close their cycle within this (m)", gt=0)
    agree_deg: float = setting(1.0, help="... and this (deg)", gt=0)
    agree_step_m: float = setting(0.05, help="... plus this per odometry step between them (m)", ge=0)
    agree_step_deg: float = setting(0.5, help="... and this (deg)", ge=0)
    robust_prune: bool = setting(True, help="Open3D line-process pass (uncertain loop edges) to prune aliases")
    robust_odometry_scale: float = setting(0.04, help="odometry information scale in that pass (sigmas x5)", gt=0)

    def validate(self) -> None:
        """Bounds, and a drift-level range that is a range."""
        super().validate()
        if self.drift_scale_min > self.drift_scale_max:
            from dungeon.errors import ConfigError

            raise ConfigError("drift_scale_min must not exceed drift_scale_max", field="drift_scale_min")


@dataclass(frozen=True)
class OdometryEdge:
    """Consecutive fragments ``i`` -> ``j``: measured relative pose and its information."""

    i: int
    j: int
    information: np.ndarray  # (6, 6) Open3D order rx ry rz tx ty tz
    kind: str = "odometry"  # 'odometry' | 'break' (a jump or lost tracking in between)
    measurement: np.ndarray | None = None  # (4, 4) pose of i in j's frame; None: from the references
    #: a break edge resting on a registration (bridge, depth-checked jump): the weak edge used
    #: instead when the loops overrule that registration
    fallback: "OdometryEdge | None" = None
    breaks: tuple[int, ...] = ()  # start frames of the breaks this edge spans

    def measured(self, references: Sequence[np.ndarray]) -> np.ndarray:
        """The relative pose this edge asserts (i's pose in j's frame)."""
        if self.measurement is not None:
            return np.asarray(self.measurement, float)
        return invert(np.asarray(references[self.j])) @ np.asarray(references[self.i])


@dataclass(frozen=True)
class LoopVerdict:
    """What became of one registered loop (or bridge): kept in the graph, or why not."""

    source: int
    target: int
    kind: str
    kept: bool
    stage: str  # registration | prior | agreement | robust | residual | kept
    reason: str = ""


@dataclass
class GraphResult:
    """Optimized fragment-to-world poses, one verdict per input loop, and how the solve went."""

    poses: list[np.ndarray]
    verdicts: list[LoopVerdict]
    drift_level: tuple = (1.0, 1.0)  # fitted factors on the drift model's (yaw, horizontal) sigmas
    kept_reported: bool = True
    solves: int = 0
    loop_chi2_raw: float = 0.0
    loop_chi2_optimized: float = 0.0
    counts: dict = field(default_factory=dict)
    overruled_breaks: list[int] = field(default_factory=list)  # start frames of breaks whose registration lost

    @property
    def kept(self) -> list[int]:
        """Indices of the loops kept in the final graph."""
        return [k for k, v in enumerate(self.verdicts) if v.kept]


def prior_sigma(distance_m: float, cfg: GraphConfig, scale: float = 1.0) -> float:
    """How far (m, 1 sigma) two fragments' reported relative pose may be off after walking ``distance_m``."""
    return max(cfg.prior_floor_m, scale * cfg.drift_fraction * distance_m)


def odometry_information(distance_m: float, dt_s: float, cfg: GraphConfig) -> np.ndarray:
    """Information of a reported relative pose from the drift model (Open3D order rx ry rz tx ty tz)."""
    yaw = np.radians(cfg.drift_yaw_deg_per_min * dt_s / 60.0) + np.radians(cfg.drift_yaw_floor_deg)
    tilt = np.radians(cfg.drift_tilt_deg)
    horiz = cfg.drift_fraction * distance_m + cfg.drift_floor_m + yaw * distance_m * cfg.yaw_lever
    vert = cfg.vertical_share * cfg.drift_fraction * distance_m + cfg.drift_floor_m
    sig = np.array([tilt, yaw, tilt, horiz, vert, horiz])
    return np.diag(1.0 / sig ** 2)


def edge_information(distance_m: float, dt_s: float, cfg: GraphConfig, extra_cov: np.ndarray) -> np.ndarray:
    """Information of an edge that carries the drift model plus an extra (break) covariance."""
    return np.linalg.inv(np.linalg.inv(odometry_information(distance_m, dt_s, cfg)) + extra_cov)


# ------------------------------------------------------------------------------------ graph
def _level_info(e: OdometryEdge, level: np.ndarray | float) -> np.ndarray:
    """An edge's information at drift level ``level`` (sigma factors; break edges keep theirs)."""
    if e.kind != "odometry":
        return e.information
    d = 1.0 / np.broadcast_to(np.asarray(level, float), (6,))
    return e.information * np.outer(d, d)


def _pose_graph(references: Sequence[np.ndarray], odometry: Sequence[OdometryEdge], level: np.ndarray | float,
                loops: Sequence[PairResult], loop_infos: Sequence[np.ndarray], *, uncertain: bool):
    """An Open3D pose graph: one node per fragment, odometry edges, then loop edges."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    g = reg.PoseGraph()
    for r in references:
        g.nodes.append(reg.PoseGraphNode(np.asarray(r, float)))
    for e in odometry:
        g.edges.append(reg.PoseGraphEdge(e.i, e.j, e.measured(references), _level_info(e, level), uncertain=False))
    for lp, info in zip(loops, loop_infos):
        g.edges.append(reg.PoseGraphEdge(lp.source, lp.target, np.asarray(lp.transformation), info,
                                         uncertain=uncertain))
    return g


def _optimize(g, cfg: GraphConfig) -> None:
    """Open3D's global Levenberg-Marquardt optimization of ``g`` in place."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    opt = reg.GlobalOptimizationOption(
        max_correspondence_distance=cfg.max_correspondence_m, edge_prune_threshold=cfg.edge_prune_threshold,
        preference_loop_closure=cfg.preference_loop_closure, reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(g, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), opt)


def solve(references: Sequence[np.ndarray], odometry: Sequence[OdometryEdge], loops: Sequence[PairResult],
          loop_infos: Sequence[np.ndarray], cfg: GraphConfig, level: np.ndarray | float = 1.0) -> list[np.ndarray]:
    """Optimized poses of the graph of ``odometry`` and ``loops`` (the references when there are no loops)."""
    g = _pose_graph(references, odometry, level, loops, loop_infos, uncertain=False)
    if loops:
        _optimize(g, cfg)
    return [np.asarray(n.pose) for n in g.nodes]


def edge_strains(references: Sequence[np.ndarray], odometry: Sequence[OdometryEdge], poses: Sequence[np.ndarray],
                 level: np.ndarray | float = 1.0) -> np.ndarray:
    """Mahalanobis distance (sigmas of its model) by which ``poses`` bend each odometry edge."""
    out = np.zeros(len(odometry))
    for k, e in enumerate(odometry):
        v = error_vector(invert(e.measured(references)) @ invert(poses[e.j]) @ poses[e.i])
        out[k] = float(np.sqrt(max(v @ _level_info(e, level) @ v, 0.0)))
    return out


def odometry_strain(references: Sequence[np.ndarray], odometry: Sequence[OdometryEdge], poses: Sequence[np.ndarray],
                    level: np.ndarray | float = 1.0) -> float:
    """Largest Mahalanobis distance (sigmas of the drift model) by which ``poses`` bend an odometry edge."""
    strains = edge_strains(references, odometry, poses, level)
    return float(strains.max()) if len(strains) else 0.0


def _odometry_covariances(n_nodes: int, odometry: Sequence[OdometryEdge], level: np.ndarray | float) -> np.ndarray:
    """(n - 1, 6, 6): covariance of each consecutive odometry edge at drift level ``level``."""
    cov = np.zeros((max(n_nodes - 1, 0), 6, 6))
    for e in odometry:
        if e.j == e.i + 1:
            cov[e.i] = np.linalg.inv(_level_info(e, level))
    return cov


def consistent_set(loops: Sequence[PairResult], references: Sequence[np.ndarray], odo_cov: np.ndarray,
                   covs: Sequence[np.ndarray], cfg: GraphConfig) -> list[int]:
    """Indices of a large set of mutually consistent loops (greedy maximum clique of pairwise agreement)."""
    n = len(loops)
    ok = np.eye(n, dtype=bool)
    far = []
    for i in range(n):
        for j in range(i + 1, n):
            near = lc.same_revisit_agree(loops[i], loops[j], references, cfg.revisit_steps, cfg.agree_m,
                                         cfg.agree_deg, cfg.agree_step_m, cfg.agree_step_deg)
            if near is None:
                far.append((i, j))
            else:
                ok[i, j] = ok[j, i] = near
    if far:  # loops of different revisits: the cycle test, batched
        ij = np.asarray(far)
        agree = lc.pair_consistencies(loops, references, odo_cov, covs, ij) <= np.sqrt(cfg.consistency_chi2)
        ok[ij[:, 0], ij[:, 1]] = ok[ij[:, 1], ij[:, 0]] = agree
    degree = ok.sum(1)
    members: list[int] = []
    for k in sorted(range(n), key=lambda k: (-degree[k], -loops[k].fitness)):
        if all(ok[k, m] for m in members):
            members.append(k)
    return sorted(members)


def robust_prune(references: Sequence[np.ndarray], odometry: Sequence[OdometryEdge], loops: Sequence[PairResult],
                 infos: Sequence[np.ndarray], cfg: GraphConfig, level: np.ndarray) -> set[int]:
    """Indices of the loops Open3D's robust optimization keeps (loop edges uncertain, line process).

    Odometry is softened (``robust_odometry_scale``) so that a large but real drift is not
    mistaken for an alias; aliases still cannot all be satisfied together and get pruned.
    """
    g = _pose_graph(references, odometry, level / np.sqrt(cfg.robust_odometry_scale), loops, infos, uncertain=True)
    _optimize(g, cfg)
    kept = {(e.source_node_id, e.target_node_id) for e in g.edges if e.uncertain}
    return {k for k, lp in enumerate(loops) if (lp.source, lp.target) in kept}


def _screen(loops: list[int], all_loops: Sequence[PairResult], refs: list[np.ndarray],
            odometry: Sequence[OdometryEdge], covs: dict[int, np.ndarray], level: np.ndarray,
            cfg: GraphConfig) -> tuple[list[int], dict[int, tuple[str, str]]]:
    """The loops passing the drift prior and the agreement test at drift level ``level``; why the others not."""
    odo_cov = _odometry_covariances(len(refs), odometry, level)
    why: dict[int, tuple[str, str]] = {}
    gated = []
    for k in loops:
        m = lc.correction_sigmas(all_loops[k], refs, odo_cov, covs[k])
        if m > cfg.gate_sigmas:
            why[k] = ("prior", f"correction {m:.1f} sigma beyond the drift prior "
                               f"(drift level x{level[1]:.2f} yaw, x{level[3]:.2f} shift)")
        else:
            gated.append(k)
    members = consistent_set([all_loops[k] for k in gated], refs, odo_cov, [covs[k] for k in gated], cfg)
    kept = [gated[m] for m in members]
    for k in gated:
        if k not in kept:
            why[k] = ("agreement", "disagrees with the other loops (cycle not closed)")
    return kept, why


def optimize(references: Sequence[np.ndarray], odometry: Sequence[OdometryEdge], loops: Sequence[PairResult],
             cfg: GraphConfig) -> GraphResult:
    """Pose-graph optimization of the loops that survive the drift prior and agree with each other.

    1. prior gate and agreement at the current drift level: a loop's correction must be within
       ``gate_sigmas`` of the drift accumulated between its fragments plus the loop's own
       (floored) uncertainty; of the rest, the largest set that pairwise closes its cycles
       (``consistency_chi2``; tighter for loops of the same revisit) is kept;
    2. the drift level is fitted to the kept loops (``drift_scale_min..max``) and step 1 repeated
       (``drift_fit_rounds``), so harsh drift is not mistaken for aliases;
    3. Open3D's robust optimization (loop edges uncertain) prunes loops that the others and the
       softened odometry cannot reconcile (ignored when it would prune every loop);
    4. one batch solve, then the worst loop left violated beyond ``residual_chi2`` (or an
       odometry edge bent beyond ``max_odometry_sigmas``) is dropped and the graph re-solved;
       when the most bent edge is a break edge resting on one registration (a bridge), the
       agreeing loops overrule that registration instead: the edge falls back to its weak,
       unbridged form (``overruled_breaks``) and no loop is dropped for it;
    5. if the reported poses already satisfy the kept loops within their noise (mean chi2 per
       loop below ``keep_raw_chi2``), the correction is noise: the reported poses are returned.
    """
    refs = [np.asarray(r, float) for r in references]
    n = len(loops)
    stage: dict[int, tuple[str, str]] = {k: ("registration", lp.reason) for k, lp in enumerate(loops)
                                         if not lp.verified}
    verified = [k for k, lp in enumerate(loops) if lp.verified]
    covs = {k: lc.loop_covariance(loops[k], cfg.loop_sigma_m, cfg.loop_sigma_deg) for k in verified}
    level = np.ones(6)
    kept, why = _screen(verified, loops, refs, odometry, covs, level, cfg)
    counts = {"verified": len(verified)}
    for _ in range(cfg.drift_fit_rounds):
        if len(kept) < 2:
            break
        odo_cov = _odometry_covariances(len(refs), odometry, 1.0)
        new = lc.fit_drift_level([loops[k] for k in kept], refs, odo_cov, [covs[k] for k in kept],
                                 cfg.drift_scale_min, cfg.drift_scale_max)
        done = bool(np.all(np.abs(np.log(new / level)) < 0.1))
        level = new
        if done:
            break
        kept, why = _screen(verified, loops, refs, odometry, covs, level, cfg)
    stage.update(why)
    counts.update(after_prior=len(verified) - sum(1 for s, _ in why.values() if s == "prior"), consistent=len(kept))
    infos = {k: lc.loop_information(loops[k], cfg.loop_sigma_m, cfg.loop_sigma_deg) for k in verified}
    if cfg.robust_prune and kept:
        alive = robust_prune(refs, odometry, [loops[k] for k in kept], [infos[k] for k in kept], cfg, level)
        if alive:  # pruning every loop means the drift exceeds the model, not that all loops are aliases
            for m, k in enumerate(kept):
                if m not in alive:
                    stage[k] = ("robust", "pruned by the robust (line-process) optimization")
            kept = [k for m, k in enumerate(kept) if m in alive]
    counts["robust"] = len(kept)
    poses, solves = refs, 0
    odometry = list(odometry)
    overruled: list[OdometryEdge] = []
    while kept:
        trial = solve(refs, odometry, [loops[k] for k in kept], [infos[k] for k in kept], cfg, level)
        solves += 1
        chi = [lc.loop_chi2(loops[k], trial, infos[k]) for k in kept]
        worst = int(np.argmax(chi))
        strains = edge_strains(refs, odometry, trial, level)
        strain = float(strains.max()) if len(strains) else 0.0
        if chi[worst] <= cfg.residual_chi2 and strain <= cfg.max_odometry_sigmas:
            poses = trial
            break
        bent = int(np.argmax(strains)) if len(strains) else -1
        if strain > cfg.max_odometry_sigmas and odometry[bent].fallback is not None:
            # the agreeing loops overrule the one registration across a break: weaken that edge
            overruled.append(odometry[bent])
            odometry[bent] = odometry[bent].fallback
            continue
        bad = kept.pop(worst)
        stage[bad] = ("residual", f"inconsistent with the other edges (loop chi2 {chi[worst]:.1f}; "
                                  f"odometry bent {strain:.1f} sigma)")
    raw_chi = float(np.mean([lc.loop_chi2(loops[k], refs, infos[k]) for k in kept])) if kept else 0.0
    opt_chi = float(np.mean([lc.loop_chi2(loops[k], poses, infos[k]) for k in kept])) if kept else 0.0
    kept_raw = not kept or raw_chi <= cfg.keep_raw_chi2
    if kept_raw:
        poses = refs
    verdicts = []
    for k, lp in enumerate(loops):
        s, r = stage.get(k, ("kept", ""))
        verdicts.append(LoopVerdict(lp.source, lp.target, lp.kind, s == "kept", s, r))
    counts["kept"] = len(kept)
    counts["break_edges_overruled"] = len(overruled)
    return GraphResult([np.asarray(p) for p in poses], verdicts, (float(level[1]), float(level[3])), bool(kept_raw),
                       solves, raw_chi, opt_chi, counts, [b for e in overruled for b in e.breaks])
