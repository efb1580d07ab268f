"""WiFi radio model: access points, multi-wall path loss, shadowing, fading, and change over days.

Received power of radio ``a`` at point ``x`` (dBm)::

    P = Ptx_a - PL0(f) - 10 n log10(max(d, 1 m)) - sum_walls L_w k(f) - n_floors L_f + S_a(x) + F + o_dev

* Log-distance path loss with the free-space loss at 1 m (PL0 = 40.0 dB at 2.4 GHz, 46.4 dB at
  5.2 GHz) and exponent ``n`` = 3.2 (office buildings 2.6-3.3 in Rappaport, "Wireless
  Communications", 2nd ed., 2002, table 4.6; with walls also counted this sits at the top of
  that range on purpose, so the heard-AP count and RSSI histogram match the real Equad-01 table)
  plus the COST 231 multi-wall terms (Damosso (ed.), COST Action 231 final report, 1999,
  ch. 4.7): light walls 3.4 dB, corridor walls 4 dB, outer walls 10 dB, floors 18.3 dB. Wall
  crossings are counted on the 2-D wall map; 5 GHz walls cost ``k`` = 1.6x more (5/2.4 GHz
  ratios in Zvanovec et al., "Wireless LAN networks design: site survey or propagation
  modeling?", Radioengineering 12(4), 2003). Enterprise APs at 7-14 dBm.
* ``S_a``: log-normal shadowing with an exponential spatial correlation exp(-d / d_c)
  (Gudmundson, "Correlation model for shadow fading in mobile radio systems", Electronics
  Letters 27(23), 1991); indoor sigma 3-6 dB (Rappaport, "Wireless Communications", 2nd ed.,
  2002, sec. 4.11), d_c = 8 m: the real Equad-01 table changes little between consecutive
  scans ~1 m apart (median |difference| 2 dB for an AP heard in both), so its field varies over
  metres, not centimetres. Drawn as random Fourier features (a multivariate Cauchy spectrum
  gives exactly the exponential kernel), so it is evaluated anywhere cheaply.
* ``F``: per-scan fast fading, Gaussian in dB, sigma 1.5 dB (Kaemarungsi & Krishnamurthy,
  "Properties of indoor received signal strength for WLAN location fingerprinting",
  MobiQuitous 2004, report 1-3 dB at a fixed spot without people moving; with the shadowing and
  the slow change below, consecutive simulated scans ~3 s apart still differ by a median 3 dB
  for an AP heard in both and share ~57 % of their APs, as the real table's do).
* Slow change during a walk: each AP's level wanders (an Ornstein-Uhlenbeck process, 8 dB,
  2 min): people in the corridors, doors, the controller's power adjustments. Temporal RSSI
  variation at a fixed spot with people around is several dB, up to ~10 dB from the AP's mean
  (Kaemarungsi & Krishnamurthy 2004; Youssef & Agrawala, "The Horus WLAN location determination
  system", MobiSys 2005, report deviations of up to ~10 dB over minutes). Measured on the real
  Equad-01 table (W = 30 s hold-out, rows whose nearest row outside the window is within 0.5 m):
  1-NN median 3.4 m, the same for passes in the same and in opposite directions (3.99 vs 3.87 m
  within 3 m); the previous model (4 dB, 10 min, 15 dB body loss) gave 1.7 m for same-direction
  and 4.2 m for opposite passes, so its hold-out depended on how a seed's walk happened to
  revisit its corridors (w30 2.4-4.7 m per seed). With these values: ~3.0 m same, ~3.3 m opposite.
* Body shadowing: the surveyor's body costs up to ``body_loss_db`` (8 dB) when the AP is behind
  them (orientation effects of 5-10 dB in Kaemarungsi & Krishnamurthy 2004, ~5 dB in Bahl &
  Padmanabhan, "RADAR", INFOCOM 2000; 15 dB made opposite passes far harder than same-direction
  ones, which the real table does not show).
* AP density: one corridor AP every 17 m and one in a fifth of the rooms, so that a scan hears
  about as many APs of one SSID as the real table's (median 15, p10 9, p90 20).
* Receiver sensitivity: detection probability is a logistic around -90 dBm (2 dB wide), a scan
  misses 15 % of the APs above it anyway (real consecutive scans share only ~57 % of their APs),
  and nothing below -95 dBm is reported (the real Equad-01 table has no reading below -95 dBm).
* Each scan sweeps 2.4 GHz channels first, then 5 GHz: a radio's reading is taken where the
  walker was at that moment (up to ~1.8 s before the scan completes), as its last-seen time says.
* Change over days (:meth:`RadioMap.on_day`; with ``shared_history`` one history per seed, so what
  changed by day 9 has still changed on day 10, else each day's changes drawn on their own):
  transmit-power drift (1.5 dB x sqrt(days); a random walk with ``shared_history``),
  radio-resource-management power steps of +-3/6 dB (rate 0.25/day per radio; enterprise
  controllers step power in 3 dB units), APs removed (0.05/day), added (0.01/day) and moved
  10-30 m (0.04/day), foreign devices coming and going, a per-day people/door loss per AP, and a
  furniture field (sigma 8 dB) growing as sqrt(1 - exp(-d / 6 days)). These rates are not
  measured: they are tuned so that a 1-NN map ages like the paper's Table 1 (about 2.5-3.5 m
  median after 1-2 days, about 11-12 m after 10 days on an Equad-like floor); see
  :mod:`dungeon.simulate.realism`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from dungeon.config import Config, setting
from dungeon.simulate.building import Building

F_2G4 = (2412, 2437, 2462)
F_5G = (5180, 5200, 5220, 5240, 5260, 5280, 5300, 5320, 5500, 5520, 5540, 5560, 5745, 5765, 5785, 5805)


@dataclass(frozen=True)
class RadioParams(Config):
    """Radio-model constants (defaults from the literature cited in the module docstring)."""

    tx_power_dbm: tuple[float, float] = setting((7.0, 14.0), help="transmit power range of enterprise APs (dBm)")
    pl0_2g4_db: float = setting(40.0, help="free-space loss at 1 m, 2.4 GHz (dB)", ge=0)
    pl0_5g_db: float = setting(46.4, help="free-space loss at 1 m, 5 GHz (dB)", ge=0)
    exponent: float = setting(3.2, help="log-distance path-loss exponent", gt=1.0, le=6.0)
    wall_factor_5g: float = setting(1.6, help="5 GHz wall loss / 2.4 GHz wall loss", ge=1.0)
    floor_loss_db: float = setting(18.3, help="loss per floor crossed (dB)", ge=0)
    shadow_sigma_db: float = setting(4.0, help="log-normal shadowing sigma (dB)", ge=0)
    shadow_decorrelation_m: float = setting(8.0, help="shadowing decorrelation distance (m)", gt=0)
    shadow_features: int = setting(48, help="random Fourier features per AP for the shadowing field", ge=4)
    fast_fading_db: float = setting(1.5, help="per-scan fast fading sigma (dB)", ge=0)
    temporal_sigma_db: float = setting(8.0, help="slow change of each AP's signal during a walk (people, doors, "
                                       "power control; dB, 1 sigma)", ge=0)
    temporal_tau_s: float = setting(120.0, help="... with this correlation time (s)", gt=0)
    body_loss_db: float = setting(8.0, help="surveyor's body between phone and AP, AP behind (dB)", ge=0)
    sensitivity_dbm: float = setting(-95.0, help="nothing weaker is reported (dBm)")
    detect_mid_dbm: float = setting(-90.0, help="50 % detection probability (dBm)")
    detect_width_db: float = setting(2.0, help="width of the detection logistic (dB)", gt=0)
    miss_prob: float = setting(0.15, help="an AP above sensitivity missed by a scan anyway", ge=0, lt=1)
    ap_spacing_m: float = setting(17.0, help="one corridor AP every this many metres of corridor", gt=0)
    room_ap_fraction: float = setting(0.2, help="share of rooms with their own AP", ge=0, le=1)
    foreign_aps_per_1000m2: float = setting(2.5, help="printers, hotspots, neighbours (2.4 GHz, weak)", ge=0)
    ssids: tuple[str, ...] = setting(("DungeonNet", "DungeonNet-Guest"), help="SSIDs every infrastructure AP serves")
    # --- change over days (per day) ---
    tx_drift_db_per_sqrt_day: float = setting(1.5, help="transmit-power random walk (dB per sqrt(day))", ge=0)
    rrm_rate_per_day: float = setting(0.25, help="probability/day that a radio's power gets a +-3/6 dB step", ge=0)
    remove_rate_per_day: float = setting(0.05, help="APs removed per AP per day", ge=0)
    add_rate_per_day: float = setting(0.01, help="APs added per AP per day", ge=0)
    move_rate_per_day: float = setting(0.04, help="APs moved per AP per day", ge=0)
    move_distance_m: tuple[float, float] = setting((10.0, 30.0), help="how far a moved AP goes (m)")
    change_sigma_db: float = setting(8.0, help="furniture/people/doors: sigma of a field that grows in ...", ge=0)
    change_days: float = setting(6.0, help="... as sqrt(1 - exp(-d / change_days))", gt=0)
    people_loss_db: float = setting(3.0, help="per-day random body/crowd/door loss per AP (half-normal sigma)", ge=0)
    shared_history: bool = setting(False, help="one history of changes per seed: what was removed, moved or "
                                   "stepped by day 9 stays so on day 10 (a phone walk of day 9 can refresh "
                                   "day 10); off: each day draws its changes on its own (the tuned realism)")


@dataclass
class RadioMap:
    """All radios of a building on one day, as arrays (one row per BSSID)."""

    params: RadioParams
    bssids: list[str]
    ssids: list[str]
    freqs: np.ndarray  # (R,) MHz
    phys: np.ndarray  # (R,) physical AP index
    tx: np.ndarray  # (R,) dBm
    active: np.ndarray  # (R,) bool
    foreign: np.ndarray  # (R,) bool
    ap_pos: np.ndarray  # (P, 3) physical AP positions, building frame
    ap_floor: np.ndarray  # (P,)
    ap_kind: list[str]  # (P,) corridor/room/foreign
    shadow_w: np.ndarray  # (P, F, 2) Fourier frequencies
    shadow_b: np.ndarray  # (P, F) phases
    shadow_w2: np.ndarray  # (P, F, 2) change-field frequencies (furniture/people)
    shadow_b2: np.ndarray
    env_mix: float = 0.0  # growth of the change field, 0 on day 0 -> 1
    extra_loss: np.ndarray | None = None  # (P,) people/crowd loss on this day
    day: float = 0.0

    # --- propagation -----------------------------------------------------------------
    def _shadow(self, xy: np.ndarray) -> np.ndarray:
        """Shadowing (N, P) in dB at points (N, 2)."""
        p = self.params
        F = self.shadow_w.shape[1]
        ph = np.einsum("nd,pfd->npf", xy, self.shadow_w) + self.shadow_b[None]
        s0 = np.cos(ph).sum(-1) * np.sqrt(2.0 / F)
        if self.env_mix <= 0:
            return p.shadow_sigma_db * s0
        ph2 = np.einsum("nd,pfd->npf", xy, self.shadow_w2) + self.shadow_b2[None]
        s1 = np.cos(ph2).sum(-1) * np.sqrt(2.0 / F)
        return p.shadow_sigma_db * s0 + p.change_sigma_db * self.env_mix * s1

    def mean_rssi(
        self, positions: np.ndarray, building: Building, floors: np.ndarray | None = None, heading: np.ndarray | None = None
    ) -> np.ndarray:
        """Local-mean received power (N, R) in dBm at building-frame points (no fast fading).

        With ``heading`` (walking direction, radians) the surveyor's body shadows APs behind them.
        """
        p = self.params
        pos = np.atleast_2d(np.asarray(positions, dtype=float))
        if floors is None:
            floors = np.floor(pos[:, 2] / building.params.floor_height).astype(int)
        walls = building.walls
        wl = building.wall_loss_db
        P = len(self.ap_pos)
        loss_w = np.zeros((len(pos), P))
        for k in range(P):
            loss_w[:, k] = _wall_loss(pos[:, :2], self.ap_pos[k, :2], walls, wl)
        d = np.linalg.norm(pos[:, None, :] - self.ap_pos[None], axis=-1)
        nfl = np.abs(floors[:, None] - self.ap_floor[None])
        shadow = self._shadow(pos[:, :2])
        people = 0.0 if self.extra_loss is None else self.extra_loss[None]
        body = 0.0
        if heading is not None:
            to_ap = np.arctan2(self.ap_pos[None, :, 1] - pos[:, None, 1], self.ap_pos[None, :, 0] - pos[:, None, 0])
            body = p.body_loss_db * (1.0 - np.cos(to_ap - np.asarray(heading)[:, None])) / 2.0
        is5 = self.freqs >= 5000
        pl0 = np.where(is5, p.pl0_5g_db, p.pl0_2g4_db)
        kw = np.where(is5, p.wall_factor_5g, 1.0)
        ph = self.phys
        rssi = (
            self.tx[None]
            - pl0[None]
            - 10 * p.exponent * np.log10(np.maximum(d[:, ph], 1.0))
            - loss_w[:, ph] * kw[None]
            - nfl[:, ph] * p.floor_loss_db
            + shadow[:, ph]
            - (people[:, ph] if np.ndim(people) else 0.0)
            - (body[:, ph] if np.ndim(body) else 0.0)
        )
        rssi[:, ~self.active] = -np.inf
        return rssi

    def slow_change(self, times: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(S, R) dB: each physical AP's slowly wandering offset at ``times`` (an Ornstein-Uhlenbeck process)."""
        p = self.params
        t = np.asarray(times, float)
        P = len(self.ap_pos)
        out = np.zeros((len(t), P))
        if p.temporal_sigma_db <= 0 or len(t) == 0:
            return out[:, self.phys]
        x = rng.normal(0.0, p.temporal_sigma_db, P)
        out[0] = x
        for k in range(1, len(t)):
            a = np.exp(-max(t[k] - t[k - 1], 0.0) / p.temporal_tau_s)
            x = a * x + np.sqrt(1 - a * a) * rng.normal(0.0, p.temporal_sigma_db, P)
            out[k] = x
        return out[:, self.phys]

    def scan(self, mean: np.ndarray, rng: np.random.Generator, device_offset_db: float = 0.0) -> np.ndarray:
        """Observed scans from local means: fading, offset, detection, 1 dB ints; NaN = not heard."""
        p = self.params
        obs = mean + rng.normal(0.0, p.fast_fading_db, mean.shape) + device_offset_db
        prob = 1.0 / (1.0 + np.exp(-(obs - p.detect_mid_dbm) / p.detect_width_db))
        heard = (obs >= p.sensitivity_dbm) & (rng.random(mean.shape) < prob * (1 - p.miss_prob))
        out = np.where(heard, np.round(obs), np.nan)
        return np.minimum(out, -20.0)

    # --- change over days ------------------------------------------------------------------
    def on_day(self, day: float, building: Building, seed: int) -> "RadioMap":
        """This radio map ``day`` days later (day-0 map in, deterministic for ``seed``)."""
        if day <= 0:
            return self
        p = self.params
        if not p.shared_history:
            return self._on_day_drawn(day, building, seed)
        rng = np.random.default_rng([seed, int(round(day * 1000)), 77])  # this day's own: crowds, doors
        life = np.random.default_rng([seed, 77, 1])  # the building's history: the same on every day
        R, P = len(self.bssids), len(self.ap_pos)
        u_step, step_db = life.random(R), life.choice([-6.0, -3.0, 3.0, 6.0], R)
        u_remove, u_move, u_foreign = life.random(P), life.random(P), life.random(P)
        ang, dist = life.uniform(0, 2 * np.pi, P), life.uniform(*p.move_distance_m, P)
        # transmit power: a random walk over whole days (linear within a day), sampled at ``day``
        whole = int(math.floor(day))
        z = np.random.default_rng([seed, 77, 2]).normal(0.0, 1.0, (whole + 1, R))
        walk = z[:whole].sum(0) + (day - whole) * z[whole]
        tx = self.tx + p.tx_drift_db_per_sqrt_day * walk
        tx = tx + (u_step < 1 - np.exp(-p.rrm_rate_per_day * day)) * step_db
        # physical APs removed / moved (once removed or moved, for good)
        infra = np.array([k != "foreign" for k in self.ap_kind])
        removed = u_remove < 1 - np.exp(-p.remove_rate_per_day * day)
        moved = (u_move < 1 - np.exp(-p.move_rate_per_day * day)) & ~removed
        ap_pos = self.ap_pos.copy()
        if moved.any():
            ap_pos[moved, 0] = np.clip(ap_pos[moved, 0] + dist[moved] * np.cos(ang[moved]), 0.5, building.params.width - 0.5)
            ap_pos[moved, 1] = np.clip(ap_pos[moved, 1] + dist[moved] * np.sin(ang[moved]), 0.5, building.params.depth - 0.5)
        active = self.active & ~removed[self.phys]
        # foreign APs come and go more (phones, hotspots): half of them replaced per ~10 days
        foreign_gone = (u_foreign < 1 - np.exp(-0.07 * day)) & ~infra
        active &= ~foreign_gone[self.phys]
        new = self._aged(day, tx, active, ap_pos, np.abs(rng.normal(0, p.people_loss_db, P)))
        # APs added: a Poisson process of installations, the k-th always the same AP
        gaps = np.random.default_rng([seed, 77, 3]).exponential(1.0 / max(p.add_rate_per_day * infra.sum(), 1e-12), 4096)
        n_add = int(np.searchsorted(np.cumsum(gaps), day, side="right"))
        for k in range(n_add):
            new = _add_aps(new, building, np.random.default_rng([seed, 77, 4, k]), 1, kind="room")
        return new

    def _aged(self, day: float, tx: np.ndarray, active: np.ndarray, ap_pos: np.ndarray,
              extra_loss: np.ndarray) -> "RadioMap":
        """This map with a later day's powers, radios on, AP positions, crowd loss and furniture field."""
        return replace(self, tx=tx, active=active, ap_pos=ap_pos, extra_loss=extra_loss, day=float(day),
                       env_mix=float(np.sqrt(1 - np.exp(-day / self.params.change_days))))

    def _on_day_drawn(self, day: float, building: Building, seed: int) -> "RadioMap":
        """``on_day`` with each day's changes drawn on their own (``shared_history`` off)."""
        p = self.params
        rng = np.random.default_rng([seed, int(round(day * 1000)), 77])
        R = len(self.bssids)
        tx = self.tx + rng.normal(0, p.tx_drift_db_per_sqrt_day * np.sqrt(day), R)
        steps = rng.random(R) < 1 - np.exp(-p.rrm_rate_per_day * day)
        tx = tx + steps * rng.choice([-6.0, -3.0, 3.0, 6.0], R)
        # physical APs removed / moved
        P = len(self.ap_pos)
        infra = np.array([k != "foreign" for k in self.ap_kind])
        removed = rng.random(P) < 1 - np.exp(-p.remove_rate_per_day * day)
        moved = (rng.random(P) < 1 - np.exp(-p.move_rate_per_day * day)) & ~removed
        ap_pos = self.ap_pos.copy()
        if moved.any():
            ang = rng.uniform(0, 2 * np.pi, moved.sum())
            dist = rng.uniform(*p.move_distance_m, moved.sum())
            ap_pos[moved, 0] = np.clip(ap_pos[moved, 0] + dist * np.cos(ang), 0.5, building.params.width - 0.5)
            ap_pos[moved, 1] = np.clip(ap_pos[moved, 1] + dist * np.sin(ang), 0.5, building.params.depth - 0.5)
        active = self.active & ~removed[self.phys]
        # foreign APs come and go more (phones, hotspots): half of them replaced per ~10 days
        foreign_gone = (rng.random(P) < 1 - np.exp(-0.07 * day)) & ~infra
        active &= ~foreign_gone[self.phys]
        new = self._aged(day, tx, active, ap_pos, np.abs(rng.normal(0, p.people_loss_db, P)))
        n_add = rng.poisson(p.add_rate_per_day * day * infra.sum())
        if n_add:
            new = _add_aps(new, building, rng, n_add, kind="room")
        return new

    def aps_json(self, building: Building) -> list[dict]:
        """Every radio with its physical AP position (building frame) as JSON-ready dicts."""
        out = []
        for r, b in enumerate(self.bssids):
            k = int(self.phys[r])
            out.append(
                {
                    "bssid": b,
                    "ssid": self.ssids[r],
                    "freq": int(self.freqs[r]),
                    "tx_power_dbm": round(float(self.tx[r]), 2),
                    "active": bool(self.active[r]),
                    "ap": k,
                    "kind": self.ap_kind[k],
                    "position": [round(float(v), 3) for v in self.ap_pos[k]],
                    "floor": int(self.ap_floor[k]),
                }
            )
        return out


def _wall_loss(pts: np.ndarray, ap: np.ndarray, walls: np.ndarray, loss: np.ndarray) -> np.ndarray:
    """Sum of the losses of walls crossed by the segments pts[i] -> ap (N,)."""
    c, d = walls[:, :2], walls[:, 2:]
    e = d - c  # (M, 2)

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    d1 = cross(e[None], pts[:, None] - c[None])  # (N, M)
    d2 = cross(e, ap[None] - c)  # (M,)
    ba = ap[None] - pts  # (N, 2)
    d3 = cross(ba[:, None], c[None] - pts[:, None])
    d4 = cross(ba[:, None], d[None] - pts[:, None])
    hit = (d1 * d2[None] < 0) & (d3 * d4 < 0)
    return hit.astype(float) @ loss


def _add_aps(rm: RadioMap, building: Building, rng: np.random.Generator, n: int, kind: str) -> RadioMap:
    """Append ``n`` new dual-band infrastructure APs in random rooms."""
    rooms = list(building.rooms.values())
    pos, fl = [], []
    for _ in range(n):
        x, y = rooms[int(rng.integers(len(rooms)))]
        f = int(rng.integers(building.params.floors))
        pos.append((x, y, building.floor_z(f) + building.params.wall_height - 0.2))
        fl.append(f)
    spec = _radios_for(rng, len(rm.ap_pos), np.array(pos), rm.params, kind)
    return _append(rm, np.array(pos), np.array(fl), [kind] * n, spec, rng)


def _radios_for(rng, first_phys: int, pos: np.ndarray, p: RadioParams, kind: str):
    bssids, ssids, freqs, phys, tx, foreign = [], [], [], [], [], []
    for k in range(len(pos)):
        if kind == "foreign":
            mac = rng.integers(0, 256, 6)
            mac[0] = (mac[0] & 0xFC) | 0x02  # locally administered (hotspots, printers)
            bssids.append(":".join(f"{v:02x}" for v in mac))
            ssids.append("" if rng.random() < 0.2 else f"Device-{int(rng.integers(1000, 9999))}")
            freqs.append(int(rng.choice(F_2G4)))
            phys.append(first_phys + k)
            tx.append(float(rng.uniform(5.0, 12.0)))
            foreign.append(True)
            continue
        base = int(rng.integers(0, 1 << 16))
        b1, b2 = base >> 8, base & 0xFF
        b3 = int(rng.integers(0, 16)) << 4 & 0xE0
        f24, f5 = int(rng.choice(F_2G4)), int(rng.choice(F_5G))
        t24, t5 = rng.uniform(*p.tx_power_dbm), rng.uniform(*p.tx_power_dbm)
        for band, (f, t) in enumerate(((f24, t24), (f5, t5))):
            for s, name in enumerate(p.ssids):
                bssids.append(f"04:bd:88:{b1:02x}:{b2:02x}:{b3 | band << 4 | s:02x}")
                ssids.append(name)
                freqs.append(f)
                phys.append(first_phys + k)
                tx.append(float(t))
                foreign.append(False)
    return bssids, ssids, np.array(freqs), np.array(phys), np.array(tx), np.array(foreign, dtype=bool)


def _features(rng: np.random.Generator, n: int, p: RadioParams) -> tuple[np.ndarray, np.ndarray]:
    """Random Fourier features of the 2-D exponential kernel exp(-r / d_c)."""
    z = rng.normal(size=(n, p.shadow_features, 2))
    u = np.abs(rng.normal(size=(n, p.shadow_features, 1))) + 1e-9
    w = z / (u * p.shadow_decorrelation_m)  # multivariate Cauchy, scale 1/d_c
    b = rng.uniform(0, 2 * np.pi, (n, p.shadow_features))
    return w, b


def _append(rm: RadioMap, pos, fl, kinds, spec, rng) -> RadioMap:
    bssids, ssids, freqs, phys, tx, foreign = spec
    w, b = _features(rng, len(pos), rm.params)
    w2, b2 = _features(rng, len(pos), rm.params)
    extra = None if rm.extra_loss is None else np.concatenate([rm.extra_loss, np.zeros(len(pos))])
    return replace(
        rm,
        bssids=rm.bssids + bssids,
        ssids=rm.ssids + ssids,
        freqs=np.concatenate([rm.freqs, freqs]).astype(int),
        phys=np.concatenate([rm.phys, phys]).astype(int),
        tx=np.concatenate([rm.tx, tx]),
        active=np.concatenate([rm.active, np.ones(len(bssids), dtype=bool)]),
        foreign=np.concatenate([rm.foreign, foreign]),
        ap_pos=np.concatenate([rm.ap_pos, pos]),
        ap_floor=np.concatenate([rm.ap_floor, fl]).astype(int),
        ap_kind=rm.ap_kind + list(kinds),
        shadow_w=np.concatenate([rm.shadow_w, w]),
        shadow_b=np.concatenate([rm.shadow_b, b]),
        shadow_w2=np.concatenate([rm.shadow_w2, w2]),
        shadow_b2=np.concatenate([rm.shadow_b2, b2]),
        extra_loss=extra,
    )


def make_radio_map(building: Building, params: RadioParams | None = None, seed: int = 0) -> RadioMap:
    """Place APs in corridors and rooms of every floor and draw their radios (day 0)."""
    p = params or RadioParams()
    rng = np.random.default_rng([seed, 4242])
    bp = building.params
    pos, fl, kinds = [], [], []
    for f in range(bp.floors):
        zc = building.floor_z(f) + bp.wall_height - 0.2
        for (x0, y0), (x1, y1) in building.segments:
            length = float(np.hypot(x1 - x0, y1 - y0))
            n = max(0, int(round(length / p.ap_spacing_m)))
            if n == 0 and rng.random() < length / p.ap_spacing_m:
                n = 1
            for t in (np.arange(n) + rng.uniform(0.2, 0.8, n)) / max(n, 1):
                pos.append((x0 + t * (x1 - x0), y0 + t * (y1 - y0), zc))
                fl.append(f)
                kinds.append("corridor")
        for (x, y) in building.rooms.values():
            if rng.random() < p.room_ap_fraction:
                pos.append((x + rng.uniform(-1, 1), y + rng.uniform(-1, 1), zc))
                fl.append(f)
                kinds.append("room")
    n_infra = len(pos)
    area = bp.width * bp.depth * bp.floors
    n_foreign = rng.poisson(p.foreign_aps_per_1000m2 * area / 1000.0)
    for _ in range(n_foreign):
        f = int(rng.integers(bp.floors))
        pos.append((rng.uniform(1, bp.width - 1), rng.uniform(1, bp.depth - 1), building.floor_z(f) + rng.uniform(0.5, 2.0)))
        fl.append(f)
        kinds.append("foreign")
    pos_a, fl_a = np.array(pos, dtype=float).reshape(-1, 3), np.array(fl, dtype=int)
    empty = RadioMap(
        params=p,
        bssids=[],
        ssids=[],
        freqs=np.zeros(0, int),
        phys=np.zeros(0, int),
        tx=np.zeros(0),
        active=np.zeros(0, bool),
        foreign=np.zeros(0, bool),
        ap_pos=np.zeros((0, 3)),
        ap_floor=np.zeros(0, int),
        ap_kind=[],
        shadow_w=np.zeros((0, p.shadow_features, 2)),
        shadow_b=np.zeros((0, p.shadow_features)),
        shadow_w2=np.zeros((0, p.shadow_features, 2)),
        shadow_b2=np.zeros((0, p.shadow_features)),
    )
    rm = _append(empty, pos_a[:n_infra], fl_a[:n_infra], kinds[:n_infra], _radios_for(rng, 0, pos_a[:n_infra], p, "infra"), rng)
    rm = _append(
        rm, pos_a[n_infra:], fl_a[n_infra:], kinds[n_infra:], _radios_for(rng, n_infra, pos_a[n_infra:], p, "foreign"), rng
    )
    return rm


def radio_params_json(p: RadioParams) -> dict:
    """Radio parameters as JSON-ready data."""
    d = asdict(p)
    d["tx_power_dbm"] = list(p.tx_power_dbm)
    d["ssids"] = list(p.ssids)
    return d
