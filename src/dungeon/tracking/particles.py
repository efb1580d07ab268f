"""A particle filter on the map: PDR steps move the particles, WiFi fixes weight them, walls stop them.

Each particle is a position (x, y), a heading offset (the angle between the phone's heading and
the walking direction in the map frame: how the phone is held, plus the map's rotation from
East-North-Up) and a step-length scale (this walk's stride against the site's model). Both are
estimated per walk: they start from a prior (``heading_offset_deg`` +- ``heading_offset_sd_deg``,
or uniform when the heading is relative or the prior unknown; scale 1 +- ``step_scale_sd``) and
the fixes select among them.

- **Steps**: the steps since the last update move each particle as one polyline (the PDR track
  of the update, in the phone's frame), turned by the particle's offset plus N(0, ``heading_noise_deg``
  x sqrt(sum l^2) / sum l) and stretched by its scale x (1 + N(0, ``step_noise``)): one heading and
  one stride draw per particle and update (steps seconds apart share the phone's heading error
  and the gait; the heading draw's spread gives the end point the spread that independent
  per-step errors of ``heading_noise_deg`` would). The offset drifts by N(0, ``offset_walk_deg``)
  a step (drawn per update; half of it turns that update's steps).
- **Time**: positions diffuse by ``diffusion_mps`` x sqrt(dt) per update (steps the detector
  missed). All moves of an update are drawn at once and wall-checked in one call.
- **Walls**: a move that crosses a blocked cell leaves the particle where it was with its weight
  times ``wall_pass_prob`` (the map may be wrong: a door, a moved shelf); when that would remove
  nearly all particles the walls are ignored for that step rather than losing the track.
- **Fix**: the k-NN estimate's calibrated radius is the ``uncertainty_quantile`` circle of a 2-D
  Gaussian (as in the Kalman tracker), mixed with a uniform outlier of weight ``outlier_prob``
  over a disc of ``outlier_radius_m`` (k-NN errors are heavy-tailed). A fix that the outlier
  explains better than the particles, ``lost_after`` times in a row, means the track is lost: the
  particles restart around that fix (offsets and scales kept).
- **Resampling**: systematic, when the effective sample size falls below ``resample_ess`` x N.

Randomness comes from a PCG64 generator whose state is a hash of ``(seed, call number)`` (set per
call on a per-thread generator: no seeding cost per scan), so a filter restored from
:meth:`ParticleFilter.state` continues exactly as the original would have.

Particles live in one (4, N) array (rows x, y, offset, scale): a resampling is one gather, and
every operation of an update is a handful of whole-array NumPy calls.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from dungeon.config import Config, setting
from dungeon.errors import InputError
from dungeon.tracking.kernels import fix_weights, move_particles, systematic_indices, wall_stops, weighted_moments
from dungeon.tracking.motion import Steps
from dungeon.tracking.state import TrackerState, packed_value, state_array, state_scalar
from dungeon.tracking.walls import WallMap


@dataclass(frozen=True)
class ParticleConfig(Config):
    """Particle filter settings (defaults from principles and database walks, see the module docs)."""

    particles: int = setting(1000, help="number of particles", ge=50, le=20000)
    heading_offset_deg: float = setting(0.0, help="prior mean of the walking-minus-phone heading (deg)",
                                        ge=-180, le=180)
    heading_offset_sd_deg: float | None = setting(None, help="prior sd of that offset (deg); None = unknown "
                                                  "(uniform)", gt=0, le=180, optional=True)
    offset_walk_deg: float = setting(1.5, help="random walk of the heading offset per step (deg)", ge=0)
    heading_noise_deg: float = setting(8.0, help="heading noise of one step (deg)", ge=0)
    step_scale_sd: float = setting(0.15, help="prior sd of the walk's step-length scale (calibration narrows it)",
                                   ge=0, le=1)
    step_noise: float = setting(0.1, help="relative length noise of one step", ge=0, le=1)
    diffusion_mps: float = setting(0.2, help="position random walk (m per sqrt(s))", ge=0)
    wall_pass_prob: float = setting(0.01, help="weight kept by a particle whose move crosses a wall", ge=0, le=1)
    outlier_prob: float = setting(0.1, help="chance that a fix is wild (uniform over the outlier disc)",
                                  ge=0, lt=1)
    outlier_radius_m: float = setting(30.0, help="radius (m) of the wild-fix disc", gt=0)
    fix_inflation: float = setting(1.25, help="factor on the fix's sigma (consecutive fixes are correlated; "
                                   "chosen on the MS F1/F2 database walks' own validation split)",
                                   gt=0)
    resample_ess: float = setting(0.5, help="resample when the effective sample size falls below this x N",
                                  gt=0, le=1)
    lost_after: int = setting(3, help="fixes in a row better explained as wild before the track restarts", ge=1)
    confident_offset_deg: float = setting(30.0, help="circular sd (deg) of the offsets below which the "
                                          "particles' answer is used (else the Kalman tracker's)", gt=0)

    @property
    def offset_prior_known(self) -> bool:
        """True when the heading-offset prior has a spread (not uniform)."""
        return self.heading_offset_sd_deg is not None


@dataclass(frozen=True, slots=True)
class ParticleEstimate:
    """The filter's answer: weighted mean, covariance, and how the fix was taken."""

    position: np.ndarray  # (2,)
    cov: np.ndarray  # (2, 2)
    offset_deg: float  # circular mean of the heading offsets
    offset_sd_deg: float  # circular sd
    scale: float  # mean step scale
    status: str  # 'init' | 'update' | 'outlier' | 'reset' | 'predict'


class ParticleFilter:
    """Particles over (x, y, heading offset, step scale) on one floor (see the module docstring)."""

    def __init__(self, config: ParticleConfig | None = None, walls: WallMap | None = None, *,
                 seed: int = 0, uncertainty_quantile: float = 0.68, absolute_heading: bool = True) -> None:
        self.config = config or ParticleConfig()
        self.walls = walls
        self.seed = int(seed)
        self.sigma_per_radius = 1.0 / math.sqrt(-2.0 * math.log(1.0 - uncertainty_quantile))
        self.absolute_heading = absolute_heading
        n = self.config.particles
        self.p = np.zeros((4, n))  # rows: x, y, heading offset (rad), step scale
        self.p[3] = 1.0
        self.w = np.full(n, 1.0 / n)  # normalised weights
        self.t: float | None = None
        self.initialised = False
        self.calls = 0
        self.wild = 0
        self.history: list[np.ndarray] | None = None  # past positions per fix, for the fixed-lag smoother
        self.history_len = 0

    # ------------------------------------------------------------------ views
    @property
    def xy(self) -> np.ndarray:
        """Positions (N, 2) (a view)."""
        return self.p[:2].T

    @xy.setter
    def xy(self, value: np.ndarray) -> None:
        self.p[:2] = np.asarray(value, dtype=float).T

    @property
    def offset(self) -> np.ndarray:
        """Heading offsets (N,) in radians (a view)."""
        return self.p[2]

    @offset.setter
    def offset(self, value: np.ndarray) -> None:
        self.p[2] = value

    @property
    def scale(self) -> np.ndarray:
        """Step-length scales (N,) (a view)."""
        return self.p[3]

    @scale.setter
    def scale(self, value: np.ndarray) -> None:
        self.p[3] = value

    # ------------------------------------------------------------------ state
    def state(self, prefix: str = "pf.") -> TrackerState:
        """The particles as flat state keys: ``particles`` (4, N) (rows x, y, offset, scale), ``w`` (N,),
        ``v`` = [time (NaN: none), initialised, calls, wild, absolute heading], and the ``seed``."""
        t = math.nan if self.t is None else self.t
        return {prefix + "particles": self.p.copy(), prefix + "w": self.w.copy(),
                prefix + "v": np.array([t, self.initialised, self.calls, self.wild, self.absolute_heading], float),
                prefix + "seed": self.seed}

    @classmethod
    def from_state(cls, config: ParticleConfig, state: TrackerState, walls: WallMap | None = None, *,
                   prefix: str = "pf.", uncertainty_quantile: float = 0.68) -> "ParticleFilter":
        """A filter continuing from :meth:`state` (``walls`` are not state: pass the same map)."""
        key = prefix + "v"
        t, initialised, calls, wild, absolute = state_array(state, key, (5,), optional=False, allow_nan=True).tolist()
        pf = cls(config, walls, seed=state_scalar(state, prefix + "seed", int),
                 uncertainty_quantile=uncertainty_quantile, absolute_heading=packed_value(absolute, key, bool))
        n = config.particles
        pf.p = state_array(state, prefix + "particles", (4, n), optional=False)
        pf.w = state_array(state, prefix + "w", (n,), optional=False)
        if pf.w.min() < 0 or not pf.w.sum() > 0:
            raise InputError(f"tracker state {prefix + 'w'!r}: expected non-negative weights", field=prefix + "w")
        pf.t = packed_value(t, key, float, optional=True)
        pf.initialised = packed_value(initialised, key, bool)
        pf.calls = packed_value(calls, key, int)
        pf.wild = packed_value(wild, key, int)
        return pf

    # ------------------------------------------------------------------ filtering
    def _rng(self) -> np.random.Generator:
        self.calls += 1
        return _generator(self.seed, self.calls)

    def initialise(self, time: float, fix_xy: np.ndarray, sigma: float, *, keep_motion: bool = False,
                   cov: np.ndarray | None = None, offset_prior: tuple[float, float] | None = None) -> None:
        """Spread the particles around a fix (free cells only); new offsets and scales unless kept.

        ``cov`` (2x2) replaces the isotropic ``sigma`` (e.g. the Kalman tracker's posterior);
        ``offset_prior`` (mean, sd in degrees) replaces the configured heading-offset prior.
        """
        cfg, rng, n = self.config, self._rng(), self.config.particles
        fix_xy = np.asarray(fix_xy, dtype=float)
        if cov is not None:
            L = np.linalg.cholesky(np.asarray(cov, dtype=float) + 1e-9 * np.eye(2))
            xy = fix_xy[None, :] + rng.normal(0.0, 1.0, (n, 2)) @ L.T
        else:
            xy = fix_xy[None, :] + rng.normal(0.0, sigma, (n, 2))
        if self.walls is not None:
            for _ in range(8):  # redraw the particles that landed on blocked cells
                bad = np.flatnonzero(self.walls.is_blocked(xy))
                if not len(bad):
                    break
                xy[bad] = fix_xy[None, :] + rng.normal(0.0, sigma * 1.5, (len(bad), 2))
            bad = self.walls.is_blocked(xy)
            if bad.any() and not bad.all():  # the rest copy free ones (near a wall-locked fix)
                good = np.flatnonzero(~bad)
                xy[bad] = xy[good[rng.integers(0, len(good), int(bad.sum()))]]
        self.p[:2] = xy.T
        if offset_prior is not None:
            self.p[2] = np.radians(offset_prior[0] + rng.normal(0.0, offset_prior[1], n))
            self.p[3] = np.clip(1.0 + rng.normal(0.0, cfg.step_scale_sd, n), 0.5, 1.5)
        elif not keep_motion or not self.initialised:
            if cfg.offset_prior_known and self.absolute_heading:
                self.p[2] = np.radians(cfg.heading_offset_deg + rng.normal(0.0, cfg.heading_offset_sd_deg, n))
            else:
                self.p[2] = rng.uniform(-math.pi, math.pi, n)
            self.p[3] = np.clip(1.0 + rng.normal(0.0, cfg.step_scale_sd, n), 0.5, 1.5)
        self.w = np.full(n, 1.0 / n)
        self.t, self.initialised, self.wild = time, True, 0
        if self.history is not None:
            self.history.clear()  # earlier positions belong to other particles

    def predict(self, steps: Steps, until: float) -> None:
        """Apply ``steps`` (in time order) and the diffusion up to ``until``.

        Every particle moves along the steps' polyline (turned by its offset and heading draw,
        stretched by its stride), then diffuses. With walls the path's points are made in the
        raster's pixels and checked in one call; a particle whose path meets a wall stops at its
        last point before it.
        """
        if not self.initialised:
            return
        cfg, rng = self.config, self._rng()
        n, k = cfg.particles, len(steps)
        t = self.t if self.t is not None else until
        dt = max(until - t, 0.0)
        noise = rng.standard_normal((5, n))  # heading, stride, offset walk, diffusion x and y
        p = self.p
        if k:
            ln, hd = steps.lengths, steps.headings
            # the polyline in the phone's frame, from the start: ex[j], ey[j] after j steps
            ex = np.concatenate(([0.0], np.cumsum(ln * np.cos(hd))))
            ey = np.concatenate(([0.0], np.cumsum(ln * np.sin(hd))))
            spread = math.sqrt(float(ln @ ln)) / max(float(ln.sum()), 1e-9)  # one draw for k steps
            walk = noise[2]
            walk *= math.radians(cfg.offset_walk_deg) * math.sqrt(k)
            turn = noise[0]
            turn *= math.radians(cfg.heading_noise_deg) * spread
            turn += p[2]
            turn += 0.5 * walk
            turn32 = turn.astype(np.float32)  # float32 trig is vectorised (and 1e-7 is plenty)
            cos32, sin32 = np.cos(turn32), np.sin(turn32)
        else:
            ln = cos32 = sin32 = _EMPTY
            ex = ey = _ORIGIN
        # the rest in one compiled pass: a step (ex, ey) moves a particle by (ex c - ey s, ey c + ex s)
        # with (c, s) its turn's (cos, sin) x stride, then the time's diffusion (missed steps, sway)
        radius, rows, cols = self.walls.lookup_raster if self.walls is not None else (_EMPTY32, 0, 0)
        affine = self.walls.lookup_affine if self.walls is not None else _NO_AFFINE
        ppm = self.walls.px_per_m if self.walls is not None else 1.0
        first, stop, offset = move_particles(p, noise, cos32, sin32, ex, ey, ln, cfg.step_noise,
                                             cfg.diffusion_mps * math.sqrt(dt), affine, radius, rows, cols, ppm)
        if self.walls is not None:
            self._stop_at_walls(first, stop, rng)
        # (into the array the move started from: a resampling in the wall check keeps the offsets
        # the particles had before this update's offset walk)
        p[2] = offset
        self.t = max(t, until)

    def _stop_at_walls(self, first: np.ndarray, stop: np.ndarray, rng: np.random.Generator) -> None:
        """Stop the particles whose path met a wall (``first``: their first blocked move, -1 none) at
        that move's start (``stop``); reweight and maybe resample."""
        w, ww = wall_stops(first, stop, self.p, self.w, self.config.wall_pass_prob)
        if ww < 0:  # none blocked, or (almost) every particle: the map is wrong here, not the walker
            return
        self.w = w
        self._maybe_resample(rng, ww)

    def update(self, time: float, fix_xy: np.ndarray, radius_m: float) -> str:
        """Weight by one fix (site x, y; calibrated radius); returns the status."""
        cfg = self.config
        sigma = radius_m * self.sigma_per_radius * cfg.fix_inflation
        if not self.initialised:
            self.initialise(time, fix_xy, radius_m * self.sigma_per_radius)
            return "init"
        self.calls += 1
        call = self.calls  # this update's random numbers (made only if it resamples)
        fx, fy = (float(v) for v in np.asarray(fix_xy, dtype=float)[:2])
        lik_out = cfg.outlier_prob / (math.pi * cfg.outlier_radius_m**2)
        # inlier likelihood (Gaussian), plus the outlier's (uniform over outlier_radius_m), in one pass
        w, evidence_in, ww = fix_weights(self.p, self.w, fx, fy, -0.5 / sigma**2,
                                         (1.0 - cfg.outlier_prob) / (2 * math.pi * sigma**2), lik_out)
        if evidence_in < lik_out:
            self.wild += 1
            if self.wild >= cfg.lost_after:
                self.initialise(time, fix_xy, radius_m * self.sigma_per_radius, keep_motion=True)
                return "reset"
            status = "outlier"
        else:
            self.wild = 0
            status = "update"
        self.w = w
        self._maybe_resample(call, ww)
        return status

    def _maybe_resample(self, rng: np.random.Generator | int, ww: float | None = None) -> None:
        """Systematic resampling when the effective sample size ``1 / ww`` (``ww``: the weights'
        squared sum, computed if not given) is low (``rng``: a generator, or the call number whose
        generator to make)."""
        w = self.w
        n = len(w)
        if 1.0 / (float(w @ w) if ww is None else ww) >= self.config.resample_ess * n:
            return
        if isinstance(rng, int):
            rng = _generator(self.seed, rng)
        idx = systematic_indices(w, rng.random() / n)
        self.p = self.p.take(idx, axis=1)
        self.w = np.full(n, 1.0 / n)
        if self.history is not None:  # the lineage: each survivor's own past positions
            self.history = [h[idx] for h in self.history]

    # ------------------------------------------------------------------ fixed-lag smoothing (replay)
    def keep_history(self, length: int) -> None:
        """Remember the positions of the last ``length`` fixes along each particle's lineage."""
        self.history, self.history_len = [], int(length)

    def snapshot(self) -> None:
        """Record the current positions (call after each fix)."""
        if self.history is not None:
            self.history.append(self.p[:2].T.copy())
            del self.history[:-self.history_len]

    def smoothed(self, back: int) -> np.ndarray | None:
        """Weighted mean of the positions ``back`` fixes ago along today's particles' lineages."""
        if self.history is None or back >= len(self.history):
            return None
        return self.w @ self.history[-1 - back]

    def estimate(self, status: str = "update") -> ParticleEstimate:
        """Weighted mean and covariance of the positions; offset and scale summaries."""
        o = self.p[2].astype(np.float32)  # (float32 trig is vectorised in NumPy; the sums compiled)
        mx, my, sxx, sxy, syy, c, s, scale = weighted_moments(self.p, self.w, np.cos(o), np.sin(o))
        r = min(math.hypot(c, s), 1.0)
        sd = math.degrees(math.sqrt(-2.0 * math.log(r))) if r > 1e-12 else 180.0
        return ParticleEstimate(np.array([mx, my]), np.array([[sxx, sxy], [sxy, syy]]),
                                math.degrees(math.atan2(s, c)), sd, scale, status)

    def confident(self) -> bool:
        """The heading offsets agree well enough for the particles' answer to be used."""
        return self.initialised and self.estimate().offset_sd_deg <= self.config.confident_offset_deg


_EMPTY, _EMPTY32, _ORIGIN = np.zeros(0), np.zeros(0, np.float32), np.zeros(1)
_NO_AFFINE = np.zeros((2, 3))
_MASK64 = (1 << 64) - 1
_INCREMENT = 0xDA3E39CB94B95BDB5A0F1A4E3CB4A1E5 | 1  # PCG64's stream (fixed, odd)
_local = threading.local()


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def _generator(seed: int, call: int) -> np.random.Generator:
    """This thread's generator, its state set from ``(seed, call)`` (the same pair, the same draws)."""
    gen = getattr(_local, "gen", None)
    if gen is None:
        gen = _local.gen = np.random.Generator(np.random.PCG64(0))
    hi = _splitmix64((seed & _MASK64) ^ 0x5851F42D4C957F2D)
    lo = _splitmix64(hi ^ (call & _MASK64))
    gen.bit_generator.state = {"bit_generator": "PCG64", "state": {"state": (_splitmix64(lo) << 64) | lo,
                               "inc": _INCREMENT}, "has_uint32": 0, "uinteger": 0}
    return gen
