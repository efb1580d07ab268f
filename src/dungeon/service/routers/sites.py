"""Sites: the list, one site's summary, its floor plans."""

from __future__ import annotations

import json
from typing import Optional

import numpy as np

from fastapi import Query, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from dungeon.errors import DungeonError
from dungeon.fingerprints.store import SiteStore, list_sites, site_path
from dungeon.service.context import RESERVED_SITES, ServiceContext
from dungeon.service.hot import ServiceRouter
from dungeon.service.http import FastJSON


def build(ctx: ServiceContext) -> ServiceRouter:
    """The sites router of one service."""
    router = ServiceRouter(prefix="/api/v1", tags=["sites"])

    @router.get("/sites")
    async def sites() -> FastJSON:
        """Every site in the data directory with its served version."""
        out = []
        for name in list_sites(ctx.data_dir):
            if name in RESERVED_SITES:
                continue
            try:
                v, rt = ctx.engines.current_version(name)
            except DungeonError:
                continue
            out.append({"name": name, "current_version": v,
                        "require_token": rt if rt is not None else ctx.settings.require_token_default})
        return FastJSON({"sites": out})

    @router.get("/sites/{site}")
    async def site_info(site: str, request: Request) -> FastJSON:
        """Extent, floors, database versions and floor plans of a site."""
        e = await ctx.user_engine(request, site)

        def info() -> dict:
            with SiteStore(site_path(ctx.data_dir, site), readonly=True) as st:
                versions = st.versions()
                n_surveys = len(st.surveys())
            return {
                "name": site, "current_version": e.version,
                "versions": [{k: v[k] for k in ("id", "parent_id", "created_at", "note", "fingerprints", "current")}
                             for v in versions],
                "surveys": n_surveys, "fingerprints": len(e.table), "access_points": len(e.table.bssids),
                "floors": e.floors, "extent": e.extent,
                "floorplans": {str(f): e.plan(f).describe() for f in (e.floors or [-1])},
                "require_token": ctx.require_token(e),
                "localizer": localizer_report(e.localizer),
            }

        return FastJSON(await run_in_threadpool(info))

    def localizer_report(loc: object) -> dict:
        """What the self-tuned localizer chose for this site and its internal error (loc15)."""
        report = getattr(loc, "report", None)
        return report() if callable(report) else {"chosen": [loc.describe()]}  # type: ignore[attr-defined]

    @router.get("/sites/{site}/fingerprints")
    async def fingerprints(site: str, request: Request,
                           floor: Optional[int] = Query(None, ge=-(2**31), lt=2**31)) -> FastJSON:
        """Where the served version's fingerprints are (site frame), on one floor or all: for the map page."""
        e = await ctx.user_engine(request, site)
        t = e.table
        rows = np.arange(len(t)) if floor is None else np.flatnonzero(t.floors == floor)
        rows = rows[np.all(np.isfinite(t.positions[rows]), axis=1)]
        pts = np.round(t.positions[rows], 3)
        return FastJSON({"site": site, "version": e.version, "floor": floor,
                         "points": [{"x": float(x), "y": float(y), "z": float(z), "floor": int(f)}
                                    for (x, y, z), f in zip(pts.tolist(), t.floors[rows].tolist())]})

    @router.get("/sites/{site}/floorplan.png", response_class=Response)
    async def floorplan(site: str, request: Request, floor: Optional[int] = Query(None, ge=-(2**31), lt=2**31)) -> Response:
        """The floor plan image (the site's own, or rendered from its fingerprint positions)."""
        e = await ctx.user_engine(request, site)
        plan = await run_in_threadpool(e.plan, floor if floor is not None else (e.floors[0] if e.floors else -1))
        return Response(plan.png, media_type="image/png", headers={
            "Cache-Control": "no-cache", "X-World-To-Pixel": json.dumps(plan.world_to_pixel.tolist()),
            "X-Floorplan-Source": plan.source})

    return router
