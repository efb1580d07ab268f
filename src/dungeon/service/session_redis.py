"""Tracking sessions in Redis (``redis://host:port/db``), shared by every worker of every machine.

Keys (prefix ``dungeon:``): ``session:<id>`` a hash (site, device, config, state, scans, revision,
created, last_used), ``points:<id>`` a list of track points, ``sessions`` a sorted set of ids by
last use (for the bound). Both per-session keys expire ``ttl_s`` after the last scan (Redis TTL).
A scan's commit is one Lua script, atomic in Redis: compare the revision, write, append, trim,
refresh the expiry.
"""

from __future__ import annotations

import json

from dungeon.errors import ConfigError, UnavailableError
from dungeon.service.session_store import SessionRecord, SessionStore

PREFIX = "dungeon:"

_COMMIT = """
if redis.call('HGET', KEYS[1], 'revision') ~= ARGV[1] then return 0 end
redis.call('HSET', KEYS[1], 'state', ARGV[2], 'scans', ARGV[3], 'revision', ARGV[4], 'last_used', ARGV[5])
redis.call('RPUSH', KEYS[2], ARGV[6])
redis.call('LTRIM', KEYS[2], -tonumber(ARGV[7]), -1)
redis.call('PEXPIRE', KEYS[1], ARGV[8])
redis.call('PEXPIRE', KEYS[2], ARGV[8])
redis.call('ZADD', KEYS[3], ARGV[5], ARGV[9])
return 1
"""


class RedisStore(SessionStore):
    """Sessions in the Redis database at ``url``."""

    def __init__(self, url: str, ttl_s: float, max_sessions: int, max_points: int) -> None:
        super().__init__(ttl_s, max_sessions, max_points)
        import redis

        self._redis_errors = (redis.RedisError,)
        try:
            self.r = redis.Redis.from_url(url, socket_timeout=5.0, socket_connect_timeout=5.0,
                                          health_check_interval=30)
        except ValueError as exc:
            raise ConfigError(f"sessions={url!r}: {exc}", field="sessions") from None
        self.url = url
        self._commit = self.r.register_script(_COMMIT)
        self._index = PREFIX + "sessions"

    def _keys(self, session_id: str) -> tuple[str, str]:
        return PREFIX + "session:" + session_id, PREFIX + "points:" + session_id

    def _call(self, fn, *args, **kwargs):  # noqa: ANN001, ANN202 - a thin guard
        try:
            return fn(*args, **kwargs)
        except self._redis_errors as exc:
            raise UnavailableError(f"session store {self.url} unavailable: {exc}", field="sessions") from None

    def create(self, record: SessionRecord) -> None:
        now = self.clock()
        key, _ = self._keys(record.id)
        ttl_ms = int(self.ttl_s * 1000)

        def run() -> None:
            pipe = self.r.pipeline(transaction=True)
            pipe.zremrangebyscore(self._index, "-inf", now - self.ttl_s)
            pipe.hset(key, mapping={"site": record.site, "device": record.device, "config": json.dumps(record.config),
                                    "state": record.state, "scans": record.scans, "revision": record.revision,
                                    "created": record.created, "last_used": now})
            pipe.pexpire(key, ttl_ms)
            pipe.zadd(self._index, {record.id: now})
            pipe.zcard(self._index)
            n = pipe.execute()[-1]
            if n > self.max_sessions:
                for sid, _score in self.r.zpopmin(self._index, n - self.max_sessions):
                    sid = sid.decode()
                    self.r.delete(*self._keys(sid))

        self._call(run)

    def load(self, session_id: str) -> SessionRecord | None:
        key, _ = self._keys(session_id)
        h = self._call(self.r.hgetall, key)
        if not h or b"revision" not in h:
            return None
        g = {k.decode(): v for k, v in h.items()}
        return SessionRecord(session_id, g["site"].decode(), g["device"].decode(), json.loads(g["config"]), g["state"],
                             int(g["scans"]), int(g["revision"]), float(g["created"]), float(g["last_used"]))

    def commit(self, record: SessionRecord, point: bytes, expected_revision: int) -> bool:
        key, pts = self._keys(record.id)
        now = self.clock()
        done = self._call(self._commit, keys=[key, pts, self._index],
                          args=[str(expected_revision), record.state, record.scans, str(expected_revision + 1),
                                repr(now), point, self.max_points, int(self.ttl_s * 1000), record.id])
        return int(done) == 1

    def points(self, session_id: str) -> list[bytes]:
        _, pts = self._keys(session_id)
        return list(self._call(self.r.lrange, pts, 0, -1))

    def delete(self, session_id: str) -> bool:
        def run() -> int:
            pipe = self.r.pipeline(transaction=True)
            pipe.delete(*self._keys(session_id))
            pipe.zrem(self._index, session_id)
            return pipe.execute()[0]

        return bool(self._call(run))

    def count(self) -> int:
        now = self.clock()
        return int(self._call(self.r.zcount, self._index, now - self.ttl_s, "+inf"))

    def close(self) -> None:
        try:
            self.r.close()
        except self._redis_errors:
            pass
