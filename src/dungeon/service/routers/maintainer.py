"""Maintainer endpoints (a maintainer token): upload surveys, list them, publish, roll back, site settings."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Optional

from fastapi import File, Form, Request, UploadFile
from starlette.concurrency import run_in_threadpool

from dungeon.config import DEFAULT_TZ
from dungeon.errors import InputError
from dungeon.fingerprints.store import SiteStore
from dungeon.service import schemas as s
from dungeon.service import uploads
from dungeon.service.context import ServiceContext
from dungeon.service.engine import REQUIRE_TOKEN_KEY
from dungeon.service.hot import ServiceRouter
from dungeon.service.http import FastJSON


def build(ctx: ServiceContext) -> ServiceRouter:
    """The maintainer router of one service."""
    router = ServiceRouter(prefix="/api/v1", tags=["maintainer"])
    data_dir = ctx.data_dir

    def maintainer(request: Request, site: str) -> None:
        ctx.site_name(site)
        ctx.require_maintainer(request, site)

    @router.post("/sites/{site}/surveys", status_code=201)
    async def upload_survey(
        site: str,
        request: Request,
        wifi: Optional[UploadFile] = File(None, description="WiFiCapture_*.csv"),
        multiscan: Optional[UploadFile] = File(
            None, description="the LiDAR recording folder, zipped (MultiScan, 3D Scanner App 'All Data', Stray Scanner)"),
        table: Optional[UploadFile] = File(None, description="a fingerprint table (dungeon-csv, uji)"),
        format: str = Form("dungeon-csv"),
        tz: str = Form(DEFAULT_TZ),
        name: str = Form(""),
        lidar_start: str = Form("", description="when the LiDAR recording started (ISO 8601), for apps without a date"),
    ) -> FastJSON:
        """Upload a survey: a WiFi CSV + a zipped LiDAR recording folder, or one fingerprint table."""
        maintainer(request, site)
        if table is None and (wifi is None or multiscan is None):
            raise InputError("send either 'table' or both 'wifi' and 'multiscan' (multipart files)", field="table")
        if table is not None and (wifi is not None or multiscan is not None):
            raise InputError("send 'table' alone, or 'wifi' + 'multiscan', not both", field="table")
        work = Path(tempfile.mkdtemp(prefix="dungeon-upload-"))
        limit = ctx.settings.max_upload_bytes
        try:
            if table is not None:
                path = await run_in_threadpool(uploads.save_upload, table.file, work, table.filename, "table", limit)
                result = await run_in_threadpool(uploads.import_table, data_dir, site, path, format, tz=tz, name=name)
            else:
                wp = await run_in_threadpool(uploads.save_upload, wifi.file, work, wifi.filename, "wifi", limit)
                mz = await run_in_threadpool(uploads.save_upload, multiscan.file, work, multiscan.filename,
                                             "multiscan", limit)
                result = await run_in_threadpool(uploads.ingest_recordings, data_dir, site, wp, mz, tz=tz, work=work,
                                                 max_bytes=4 * limit, name=name, lidar_start=lidar_start)
        finally:
            await run_in_threadpool(uploads.cleanup, work)
        ctx.engines.invalidate(site)
        return FastJSON({"site": site, **result}, status_code=201)

    @router.get("/sites/{site}/surveys")
    async def list_surveys(site: str, request: Request) -> FastJSON:
        """The site's surveys (maintainers)."""
        maintainer(request, site)

        def read() -> list[dict]:
            with SiteStore.open(data_dir, site, readonly=True) as st:
                return [{k: v for k, v in sv.items() if k != "sources"} for sv in st.surveys()]

        return FastJSON({"site": site, "surveys": json.loads(json.dumps(await run_in_threadpool(read), default=str))})

    @router.post("/sites/{site}/versions", status_code=201)
    async def publish_version(site: str, request: Request, body: Optional[s.PublishIn] = None) -> FastJSON:
        """Rebuild and publish a new database version from whole surveys."""
        maintainer(request, site)
        body = body or s.PublishIn()
        result = await run_in_threadpool(uploads.rebuild, data_dir, site, body.surveys, body.note, body.merge)
        ctx.engines.invalidate(site)
        return FastJSON({"site": site, **result}, status_code=201)

    @router.post("/sites/{site}/rollback")
    async def rollback(site: str, body: s.RollbackIn, request: Request) -> FastJSON:
        """Serve an earlier version again."""
        maintainer(request, site)

        def do() -> None:
            with SiteStore.open(data_dir, site) as st:
                st.rollback(body.version)

        await run_in_threadpool(do)
        ctx.engines.invalidate(site)
        return FastJSON({"site": site, "current_version": body.version})

    @router.put("/sites/{site}/settings")
    async def site_settings(site: str, body: s.SiteSettingsIn, request: Request) -> FastJSON:
        """Per-site service settings (whether user endpoints need a token)."""
        maintainer(request, site)

        def do() -> None:
            with SiteStore.open(data_dir, site) as st:
                st.set_meta(REQUIRE_TOKEN_KEY, bool(body.require_token))

        await run_in_threadpool(do)
        ctx.engines.invalidate(site)
        return FastJSON({"site": site, "require_token": body.require_token})

    return router
