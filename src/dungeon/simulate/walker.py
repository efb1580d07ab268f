"""A surveyor walking the corridors: route with loops and revisits, true camera poses, what ARKit records.

With ``room_visits`` the surveyor also walks into a share of the rooms it passes and back out (a LiDAR
survey scanning the rooms, as the real Equad-01 survey's detours; used by the realism check).

The true walk is kept in the building frame (z up). Each recording gets its own ARKit frame
(y up, origin at the first camera position, -z along the first horizontal view direction, as
ARKit's gravity-aligned world); the recorded poses (drift, relocalization jumps, limited
tracking, dropped frames) come from :mod:`dungeon.simulate.arkit`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.simulate.arkit import ArkitParams, arkit_recording
from dungeon.simulate.building import Building
from dungeon.types import ARKIT_TO_SITE


@dataclass(frozen=True)
class WalkParams(Config):
    """How the surveyor walks and holds the iPad, and how ARKit tracks it."""

    speed: float = setting(1.2, help="walking speed (m/s)", gt=0, le=3.0)
    room_visits: float = setting(0.0, help="share of the doors passed whose room the surveyor walks into and out of "
                                 "(a scanning survey; 0: corridors only)", ge=0, le=1)
    fps: float = setting(10.0, help="camera records a second written by the simulator (real app: 60)", gt=0, le=60)
    camera_height: float = setting(1.35, help="camera above the floor (m)", gt=0)
    pitch_deg: float = setting(-12.0, help="camera pitch (deg, negative = down)", ge=-90, le=90)
    sweep_deg: float = setting(55.0, help="the camera turns to the walls and back by this much (deg)", ge=0)
    sweep_period_s: float = setting(14.0, help="period of that sweep (s)", gt=0)
    lateral_m: float = setting(0.3, help="slow wander across the corridor (m)", ge=0)
    floors: tuple[int, ...] = setting((0,), help="floors to survey in turn (riding the lift between them)")
    ride_s: float = setting(10.0, help="time in the lift between floors (s)", gt=0)
    arkit: ArkitParams = nested(ArkitParams, "how ARKit tracks the walk (drift, jumps, limited tracking, drops)")


@dataclass
class Walk:
    """A true walk and its ARKit-like recording."""

    t: np.ndarray  # (N,) seconds from the first frame
    pos_b: np.ndarray  # (N, 3) true camera positions, building frame
    rot_b: np.ndarray  # (N, 3, 3) true camera-to-building rotations (ARKit camera axes)
    arkit_to_building: np.ndarray  # (4, 4)
    true_c2w: np.ndarray  # (N, 4, 4) true camera-to-ARKit-world
    reported_c2w: np.ndarray  # (N, 4, 4) drifting poses as ARKit would report them
    floor: int = 0  # the first floor walked
    events: list[dict] = field(default_factory=list)  # ARKit events (relocalization, limited, drops)
    drift: dict = field(default_factory=dict)  # the drawn ARKit drift (scale, yaw rate)

    @property
    def phone_pos_b(self) -> np.ndarray:
        """Where the phone (taped to the iPad) is: the camera position, building frame."""
        return self.pos_b


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(np.shape(a) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def surveyed_edges(building: Building, path_xy: np.ndarray, within_m: float = 1.5,
                   share: float = 0.8) -> frozenset[tuple[int, int]]:
    """Corridor edges (i, j), i < j, of which a walk passed ``share`` of the centre line within ``within_m``."""
    nodes, edges = building.corridor_graph()
    path = np.asarray(path_xy, dtype=float)[:, :2]
    kept = set()
    for a, b in edges:
        n = max(2, int(np.linalg.norm(nodes[b] - nodes[a]) / 1.0) + 1)
        pts = nodes[a] + np.linspace(0.0, 1.0, n)[:, None] * (nodes[b] - nodes[a])
        near = np.array([np.min(np.sum((path - q) ** 2, axis=1)) <= within_m ** 2 for q in pts])
        if near.mean() >= share:
            kept.add((min(a, b), max(a, b)))
    return frozenset(kept)


def plan_route(building: Building, length_m: float, rng: np.random.Generator, start: int | None = None,
               allowed: frozenset[tuple[int, int]] | None = None) -> np.ndarray:
    """Corridor waypoints (K, 2): a walk preferring unvisited corridors, so it loops and revisits.

    With ``allowed`` (edges (i, j), i < j) the walk keeps to those corridors where it can (a later
    walk through the part of the building the survey covered); a node with none of them left
    falls back to every corridor.
    """
    nodes, edges = building.corridor_graph()
    adj: dict[int, list[int]] = {i: [] for i in range(len(nodes))}
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    visits: dict[tuple[int, int], int] = {}
    inside = sorted({i for e in allowed for i in e}) if allowed else []
    if start is not None:
        cur = start
    elif inside:
        cur = int(inside[int(rng.integers(len(inside)))])
    else:
        cur = int(rng.integers(len(nodes)))
    prev = -1
    route = [cur]
    total = 0.0
    while total < length_m:
        nbrs = adj[cur]
        if allowed:
            nbrs = [n for n in nbrs if (min(cur, n), max(cur, n)) in allowed] or nbrs
        if not nbrs:
            break
        score = []
        for n in nbrs:
            key = (min(cur, n), max(cur, n))
            s = visits.get(key, 0) * 2.0 + rng.random()
            if n == prev and len(nbrs) > 1:
                s += 3.0  # avoid turning back unless at a dead end
            score.append(s)
        nxt = nbrs[int(np.argmin(score))]
        key = (min(cur, nxt), max(cur, nxt))
        visits[key] = visits.get(key, 0) + 1
        total += float(np.linalg.norm(nodes[nxt] - nodes[cur]))
        prev, cur = cur, nxt
        route.append(cur)
    return nodes[route]


def with_room_visits(building: Building, wp: np.ndarray, share: float, rng: np.random.Generator) -> np.ndarray:
    """Corridor waypoints with detours into a ``share`` of the rooms whose door is passed (in, to the room's
    centre, and back out to the corridor's centre line)."""
    hw = building.params.corridor_width / 2
    spurs = []  # (corridor point, just inside the door, room centre)
    for x0, y0, x1, y1 in building.doors:
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        n = np.array([1.0, 0.0]) if (x1 - x0) < (y1 - y0) else np.array([0.0, 1.0])
        sides = building.space_at(np.array([c + 0.8 * n, c - 0.8 * n]))
        if sides.min() != 0 or sides.max() <= 0 or int(sides.max()) not in building.rooms:
            continue
        into = n if sides[0] > 0 else -n
        spurs.append((c - into * hw, c + into * 0.8, np.array(building.rooms[int(sides.max())])))
    out = [wp[0]]
    for a, b in zip(wp[:-1], wp[1:]):
        ab = b - a
        L2 = float(ab @ ab)
        found = []
        for cp, inside, centre in spurs:
            u = float((cp - a) @ ab) / L2 if L2 > 0 else -1.0
            if 0.05 < u < 0.95 and np.linalg.norm(a + u * ab - cp) < 0.3 and rng.random() < share:
                found.append((u, cp, inside, centre))
        for u, cp, inside, centre in sorted(found, key=lambda f: f[0]):
            out += [cp, inside, centre, inside, cp]
        out.append(b)
    return np.array(out)


def _resample(wp: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    wp = wp[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    q = np.arange(0.0, s[-1], step)
    return np.stack([np.interp(q, s, wp[:, 0]), np.interp(q, s, wp[:, 1])], 1)


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = np.concatenate([np.repeat(x[:1], n, 0), x, np.repeat(x[-1:], n, 0)])
    out = np.stack([np.convolve(pad[:, d], k, mode="same") for d in range(x.shape[1])], 1)
    return out[n:-n]


def _shortest(nodes: np.ndarray, edges: list[tuple[int, int]], a: int, b: int) -> list[int]:
    """Node indices of the shortest corridor path a -> b (Dijkstra on a small graph)."""
    import heapq

    adj: dict[int, list[tuple[int, float]]] = {i: [] for i in range(len(nodes))}
    for i, j in edges:
        w = float(np.linalg.norm(nodes[i] - nodes[j]))
        adj[i].append((j, w))
        adj[j].append((i, w))
    dist, prev, pq = {a: 0.0}, {}, [(0.0, a)]
    while pq:
        d, u = heapq.heappop(pq)
        if u == b:
            break
        if d > dist.get(u, np.inf):
            continue
        for v, w in adj[u]:
            if d + w < dist.get(v, np.inf):
                dist[v], prev[v] = d + w, u
                heapq.heappush(pq, (d + w, v))
    path = [b]
    while path[-1] != a:
        path.append(prev[path[-1]])
    return path[::-1]


def _leg(wp: np.ndarray, p: WalkParams, rng: np.random.Generator, n_max: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Frames along corner-rounded waypoints at a slowly varying speed: xy (N, 2), heading (N,)."""
    dt = 1.0 / p.fps
    path = _resample(wp, 0.05)
    path = _smooth(path, int(1.6 / 0.05))  # round the corners over ~1.6 m
    if len(path) < 2:
        path = np.vstack([wp[:1], wp[:1] + 1e-3])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    cap = _speed_cap(path, s)
    n = int(s[-1] / p.speed * p.fps * 1.5) + 2 if n_max is None else n_max
    t = np.arange(n) * dt
    v = p.speed * (1.0 + 0.12 * np.sin(2 * np.pi * t / 23.0 + rng.uniform(0, 6)) + 0.05 * np.sin(2 * np.pi * t / 5.3))
    dist = np.zeros(n)
    for k in range(1, n):  # slower where the path turns sharply (a U-turn at a dead end comes to a near stop)
        dist[k] = min(dist[k - 1] + min(v[k - 1], float(np.interp(dist[k - 1], s, cap))) * dt, s[-1])
    if n_max is None:
        end = int(np.searchsorted(dist, s[-1]))
        dist = dist[:end + 1]
    xy = np.stack([np.interp(dist, s, path[:, 0]), np.interp(dist, s, path[:, 1])], 1)
    ah = np.minimum(dist + 0.6, s[-1])
    d = np.stack([np.interp(ah, s, path[:, 0]), np.interp(ah, s, path[:, 1])], 1) - xy
    heading = np.arctan2(d[:, 1], d[:, 0])
    still = np.hypot(d[:, 0], d[:, 1]) < 1e-3
    for i in np.nonzero(still)[0]:  # hold the heading when standing still
        heading[i] = heading[i - 1] if i > 0 else heading[i]
    return xy, _turn_limited(np.unwrap(heading), np.radians(MAX_TURN_DEG_S) * dt, int(round(0.5 * p.fps)))


#: sideways acceleration a walker accepts in a turn (m/s^2), and the slowest pace of a turn (m/s)
TURN_ACCEL = 0.8
MIN_SPEED = 0.2


def _speed_cap(path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Walking-speed limit (m/s) along a path: sqrt(a / curvature), and slowing down before its end."""
    d = np.gradient(path, axis=0)
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    ds = np.maximum(np.gradient(s), 1e-6)
    kappa = np.abs(np.gradient(ang)) / ds
    kappa = _smooth(kappa[:, None], 30)[:, 0]  # over ~1.5 m: people slow down before a turn
    cap = np.maximum(np.sqrt(TURN_ACCEL / np.maximum(kappa, 1e-6)), MIN_SPEED)
    cap[-1] = MIN_SPEED
    # no harder braking or speeding up than TURN_ACCEL: v^2 changes by at most 2 a ds
    step = 2 * TURN_ACCEL * np.diff(s)
    for i in range(len(cap) - 2, -1, -1):
        cap[i] = min(cap[i], np.sqrt(cap[i + 1] ** 2 + step[i]))
    for i in range(1, len(cap)):
        cap[i] = min(cap[i], np.sqrt(cap[i - 1] ** 2 + step[i - 1]))
    return cap


#: how fast a surveyor turns round (deg/s): a U-turn at a dead end takes about 1.5 s, never one frame
MAX_TURN_DEG_S = 120.0


def _turn_limited(heading: np.ndarray, max_step: float, ease: int = 0) -> np.ndarray:
    """The heading with its change per frame clipped to ``max_step`` radians (no instant U-turns),
    then averaged over ``ease`` frames so that a turn starts and stops gradually."""
    out = heading.copy()
    for i in range(1, len(out)):
        d = out[i] - out[i - 1]
        d = (d + np.pi) % (2 * np.pi) - np.pi
        out[i] = out[i - 1] + np.clip(d, -max_step, max_step)
    return _smooth(out[:, None], ease)[:, 0] if ease > 1 else out


def simulate_walk(
    building: Building,
    minutes: float,
    rng: np.random.Generator,
    params: WalkParams | None = None,
    floor: int = 0,
    allowed: frozenset[tuple[int, int]] | None = None,
) -> Walk:
    """A walk of ``minutes`` along the corridors: true poses and drifting ARKit poses.

    With ``params.floors`` listing several floors (and a building with a lift), the walk covers
    each floor in turn and rides the lift between them; otherwise it stays on ``floor``.
    ``allowed`` keeps the route to those corridor edges where it can (see :func:`plan_route`).
    """
    p = params or WalkParams()
    duration = minutes * 60.0
    n_total = int(duration * p.fps)
    floors = tuple(p.floors) if (len(p.floors) > 1 and building.lift_node is not None) else (floor,)
    if any(f < 0 or f >= building.params.floors for f in floors):
        from dungeon.errors import ConfigError

        raise ConfigError(f"walk floors {floors} outside the building's {building.params.floors} floors", field="floors")
    xs, hs, zs = [], [], []
    if len(floors) == 1:
        wp = plan_route(building, p.speed * duration * 1.05 + 5.0, rng, allowed=allowed)
        if p.room_visits > 0:
            wp = with_room_visits(building, wp, p.room_visits, rng)
        xy, hd = _leg(wp, p, rng, n_total)
        xs, hs, zs = [xy], [hd], [np.full(len(xy), building.floor_z(floors[0]))]
    else:
        nodes, edges = building.corridor_graph()
        lift = int(np.argmin(np.linalg.norm(nodes - np.array(building.lift_node), axis=1)))
        n_ride = int(p.ride_s * p.fps)
        per = (duration - p.ride_s * (len(floors) - 1)) / len(floors)
        for k, f in enumerate(floors):
            last = k == len(floors) - 1
            wp = plan_route(building, p.speed * per * (1.05 if last else 0.7), rng, start=lift, allowed=allowed)
            if not last:  # come back to the lift
                end = int(np.argmin(np.linalg.norm(nodes - wp[-1], axis=1)))
                wp = np.vstack([wp, nodes[_shortest(nodes, edges, end, lift)[1:]]])
            xy, hd = _leg(wp, p, rng, None if not last else max(1, n_total - sum(len(x) for x in xs)))
            xs.append(xy)
            hs.append(hd)
            zs.append(np.full(len(xy), building.floor_z(f)))
            if not last:  # ride: stand in the shaft, turn round, go up or down
                u = (1 - np.cos(np.linspace(0, np.pi, n_ride))) / 2
                xs.append(np.repeat(xy[-1:], n_ride, 0))
                hs.append(hd[-1] + np.pi * u)
                zs.append(building.floor_z(f) + (building.floor_z(floors[k + 1]) - building.floor_z(f)) * u)
    xy, heading, zfloor = np.concatenate(xs), np.concatenate(hs), np.concatenate(zs)
    # keep the heading continuous across legs (and no instant turn where one leg meets the next)
    heading = _turn_limited(np.unwrap(heading), np.radians(MAX_TURN_DEG_S) / p.fps, int(round(0.5 * p.fps)))
    n = len(xy)
    t = np.arange(n) / p.fps
    normal = np.stack([-np.sin(heading), np.cos(heading)], 1)
    wander = p.lateral_m * np.sin(2 * np.pi * t / 17.0 + rng.uniform(0, 6)) * np.sin(2 * np.pi * t / 41.0 + 1.0)
    xy = xy + normal * wander[:, None]
    z = zfloor + p.camera_height + 0.015 * np.sin(2 * np.pi * t * 1.8)
    pos_b = np.column_stack([xy, z])
    yaw = heading + np.deg2rad(p.sweep_deg) * np.sin(2 * np.pi * t / p.sweep_period_s + rng.uniform(0, 6))
    pitch = np.deg2rad(p.pitch_deg) + np.deg2rad(3.0) * np.sin(2 * np.pi * t / 9.0)
    roll = np.deg2rad(1.5) * np.sin(2 * np.pi * t / 7.0)
    rot_b = camera_rotation(yaw, pitch, roll)

    # ARKit world: origin at the first camera position, -z along the first horizontal view direction
    yaw0 = float(yaw[0])
    R_ab = _rz(np.array(yaw0 - np.pi / 2)) @ ARKIT_TO_SITE
    T = np.eye(4)
    T[:3, :3] = R_ab
    T[:3, 3] = pos_b[0]
    Tinv = np.linalg.inv(T)
    true_c2w = np.tile(np.eye(4), (n, 1, 1))
    true_c2w[:, :3, :3] = Tinv[:3, :3] @ rot_b
    true_c2w[:, :3, 3] = (pos_b - pos_b[0]) @ R_ab  # R_ab^T (p - p0)
    rec = arkit_recording(true_c2w, t, p.arkit, rng)
    keep = rec.keep
    return Walk(t[keep], pos_b[keep], rot_b[keep], T, true_c2w[keep], rec.reported_c2w[keep], floors[0], rec.events,
                rec.drift)


def camera_rotation(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Camera-to-building rotations (N, 3, 3), ARKit camera axes (x right, y up, z back)."""
    f = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1)
    right0 = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], -1)
    up0 = np.cross(right0, f)
    cr, sr = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right = cr * right0 + sr * up0
    up = -sr * right0 + cr * up0
    return np.stack([right, up, -f], -1)
