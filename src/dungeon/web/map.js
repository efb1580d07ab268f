// DungeonAssistant map page: floor plan, red dot with its uncertainty circle, the track (fused with the
// phone's motion where a trace carries it: solid; the Kalman-smoothed fixes otherwise: dashed),
// floor selector, and a replay of a recorded walk through the tracking API. No dependencies.
"use strict";
(function () {
  const API = "/api/v1";
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  const canvas = $("map"), ctx = canvas.getContext("2d");
  const state = {
    site: null, info: null, floor: null, plans: {}, images: {}, points: [],
    track: [], raw: [], truth: [], last: null, stop: false, running: false,
  };
  $("token").value = params.get("token") || localStorage.getItem("dungeon-token") || "";
  $("token").addEventListener("change", () => localStorage.setItem("dungeon-token", $("token").value));
  if (params.get("speed") !== null) $("speed").value = params.get("speed");

  function setStatus(text) { $("status").textContent = text; }

  async function api(path, opts = {}) {
    const headers = Object.assign({}, opts.headers || {});
    const token = $("token").value.trim();
    if (token) headers["Authorization"] = "Bearer " + token;
    if (opts.json !== undefined) { headers["Content-Type"] = "application/json"; opts.body = JSON.stringify(opts.json); }
    const r = await fetch(API + path, { method: opts.method || "GET", headers, body: opts.body });
    const ct = r.headers.get("content-type") || "";
    const body = ct.includes("json") ? await r.json() : null;
    if (!r.ok) throw new Error((body && body.detail) || (r.status + " " + r.statusText));
    return body;
  }

  function loadImage(url) {
    return new Promise((resolve, reject) => {
      const img = new Image();
      img.onload = () => resolve(img);
      img.onerror = () => reject(new Error("cannot load " + url));
      img.src = url;
    });
  }

  async function loadFloorImage(floor) {
    if (state.images[floor]) return state.images[floor];
    const token = $("token").value.trim();
    const url = `${API}/sites/${encodeURIComponent(state.site)}/floorplan.png?floor=${floor}`;
    let img;
    if (token) {  // <img> cannot send headers: fetch the bytes
      const r = await fetch(url, { headers: { Authorization: "Bearer " + token } });
      if (!r.ok) throw new Error("floor plan: " + r.status);
      img = await loadImage(URL.createObjectURL(await r.blob()));
    } else {
      img = await loadImage(url);
    }
    state.images[floor] = img;
    return img;
  }

  function plan() { return state.plans[String(state.floor)] || Object.values(state.plans)[0]; }
  function ppm(p) { const m = p.world_to_pixel; return Math.sqrt(Math.abs(m[0][0] * m[1][1] - m[0][1] * m[1][0])); }
  function toPixel(p, pt) {
    const m = p.world_to_pixel;
    return [m[0][0] * pt.x + m[0][1] * pt.y + m[0][2], m[1][0] * pt.x + m[1][1] * pt.y + m[1][2]];
  }

  function draw() {
    const p = plan(), img = state.images[state.floor];
    if (!p || !img) return;
    if (canvas.width !== img.width || canvas.height !== img.height) { canvas.width = img.width; canvas.height = img.height; }
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.drawImage(img, 0, 0);
    const lw = Math.max(1.5, img.width / 600);
    const onFloor = (q) => q.floor === null || q.floor === undefined || state.floor === null || q.floor === state.floor || q.floor < 0;
    // the fingerprints of the served version (grey)
    ctx.fillStyle = "rgba(110,110,110,0.75)";
    for (const q of state.points.filter(onFloor)) {
      const [u, v] = toPixel(p, q); ctx.beginPath(); ctx.arc(u, v, 1.3 * lw, 0, 2 * Math.PI); ctx.fill();
    }
    // truth
    const truth = state.truth.filter(onFloor);
    if (truth.length > 1) {
      ctx.strokeStyle = "rgba(46,157,72,0.8)"; ctx.lineWidth = lw; ctx.setLineDash([4 * lw, 3 * lw]);
      ctx.beginPath();
      truth.forEach((q, i) => { const [u, v] = toPixel(p, q); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
      ctx.stroke(); ctx.setLineDash([]);
    }
    // raw fixes
    ctx.fillStyle = "rgba(245,124,0,0.85)";
    for (const q of state.raw.filter(onFloor)) {
      const [u, v] = toPixel(p, q); ctx.beginPath(); ctx.arc(u, v, 1.6 * lw, 0, 2 * Math.PI); ctx.fill();
    }
    // the track: fused (phone motion + walls + fixes) solid and thick, Kalman-smoothed fixes dashed
    const tr = state.track.filter(onFloor);
    for (let i = 1; i < tr.length; i++) {
      const fused = tr[i].source === "particles";
      ctx.strokeStyle = fused ? "rgba(30,99,214,0.95)" : "rgba(30,99,214,0.6)";
      ctx.lineWidth = (fused ? 2.2 : 1.2) * lw; ctx.setLineDash(fused ? [] : [3 * lw, 2 * lw]);
      const [u0, v0] = toPixel(p, tr[i - 1]), [u1, v1] = toPixel(p, tr[i]);
      ctx.beginPath(); ctx.moveTo(u0, v0); ctx.lineTo(u1, v1); ctx.stroke();
    }
    ctx.setLineDash([]);
    // the red dot
    const d = state.last;
    if (d && onFloor(d)) {
      const [u, v] = toPixel(p, d);
      if (d.uncertainty_m) {
        ctx.fillStyle = "rgba(229,57,53,0.18)"; ctx.strokeStyle = "rgba(229,57,53,0.6)"; ctx.lineWidth = lw;
        ctx.beginPath(); ctx.arc(u, v, d.uncertainty_m * ppm(p), 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      }
      ctx.fillStyle = "#e53935"; ctx.strokeStyle = "#fff"; ctx.lineWidth = lw;
      ctx.beginPath(); ctx.arc(u, v, 5 * lw, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    }
  }

  function showDot(smoothed, index, truth) {
    const el = $("dot");
    el.dataset.status = smoothed.status;
    el.dataset.index = String(index);
    if (!smoothed.position) { $("status").textContent = smoothed.status + " (no fix yet)"; return; }
    const pt = { x: smoothed.position.x, y: smoothed.position.y, z: smoothed.position.z,
                 floor: smoothed.floor, uncertainty_m: smoothed.uncertainty_m, source: smoothed.source };
    el.dataset.source = smoothed.source || "kalman";
    if ($("motion")) $("motion").textContent = smoothed.motion ? `${smoothed.motion} (${smoothed.source || "kalman"})` : "–";
    state.last = pt;
    state.track.push(pt);
    el.dataset.x = pt.x; el.dataset.y = pt.y; el.dataset.z = pt.z;
    el.dataset.u = smoothed.pixel ? smoothed.pixel.u : ""; el.dataset.v = smoothed.pixel ? smoothed.pixel.v : "";
    el.dataset.floor = smoothed.floor; el.dataset.uncertainty = smoothed.uncertainty_m ?? "";
    $("pos").textContent = `${pt.x.toFixed(2)}, ${pt.y.toFixed(2)}, ${pt.z.toFixed(2)}`;
    $("unc").textContent = pt.uncertainty_m ? `${pt.uncertainty_m.toFixed(1)} m` : "–";
    $("count").textContent = String(index + 1);
    if (truth) {
      const e = Math.hypot(pt.x - truth.x, pt.y - truth.y);
      $("err").textContent = `${e.toFixed(2)} m`;
      el.dataset.error = e;
    }
    if (smoothed.floor !== null && smoothed.floor !== state.floor && String(smoothed.floor) in state.plans) {
      selectFloor(smoothed.floor);
    } else {
      draw();
    }
  }

  function showPlanNote() {  // a site without a plan of its own says why, and which command makes one
    const p = plan(), note = $("plannote");
    const missing = p && p.source === "rendered" ? (p.missing || "No floor plan: this site has none of its own.") : "";
    note.textContent = missing;
    note.hidden = !missing;
    document.body.dataset.plan = p ? p.source : "none";
  }

  async function selectFloor(floor) {
    state.floor = floor;
    $("floor").value = String(floor);
    showPlanNote();
    await loadFloorImage(floor);
    draw();
  }

  async function loadSite(site) {
    state.site = site;
    state.images = {}; state.track = []; state.raw = []; state.truth = []; state.last = null; state.points = [];
    state.info = await api(`/sites/${encodeURIComponent(site)}`);
    state.plans = state.info.floorplans;
    state.points = (await api(`/sites/${encodeURIComponent(site)}/fingerprints`)).points;
    document.body.dataset.fingerprints = String(state.points.length);
    const floors = state.info.floors.length ? state.info.floors : [-1];
    $("floor").innerHTML = floors.map((f) => `<option value="${f}">${f < 0 ? "ground" : f}</option>`).join("");
    await selectFloor(floors[0]);
    setStatus(`site ${site}, version ${state.info.current_version}, ${state.info.fingerprints} fingerprints`);
    document.body.dataset.site = site;
  }

  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

  async function replay(scans) {
    if (state.running) return;
    state.running = true; state.stop = false;
    document.body.dataset.replay = "running";
    state.track = []; state.raw = []; state.last = null;
    state.truth = scans.filter((s) => s.truth).map((s) => Object.assign({ floor: s.floor }, s.truth));
    try {
      const sess = await api(`/sites/${encodeURIComponent(state.site)}/sessions`, { method: "POST", json: { device: "map-page replay" } });
      document.body.dataset.session = sess.session_id;
      const delay = Number($("speed").value);
      for (let i = 0; i < scans.length && !state.stop; i++) {
        const sc = scans[i];
        const step = await api(`/sites/${encodeURIComponent(state.site)}/sessions/${sess.session_id}/scans`,
          { method: "POST", json: Object.assign({ readings: sc.readings, time: sc.time, device: sc.device || "replay" },
                                               sc.motion ? { motion: sc.motion } : {}, sc.steps ? { steps: sc.steps } : {}) });
        if (step.raw.position) state.raw.push(Object.assign({ floor: step.raw.floor }, step.raw.position));
        showDot(step.smoothed, step.index, sc.truth);
        setStatus(`replay ${i + 1}/${scans.length}: ${step.smoothed.status}`);
        if (delay > 0) await sleep(delay); else if (i % 20 === 19) await sleep(0);
      }
      setStatus(state.stop ? "replay stopped" : `replay done: ${scans.length} scans`);
      document.body.dataset.replay = state.stop ? "stopped" : "done";
    } catch (err) {
      setStatus("error: " + err.message);
      document.body.dataset.replay = "error";
    } finally {
      state.running = false;
    }
  }

  async function replaySite() {
    setStatus("loading walk…");
    const w = await api(`/sites/${encodeURIComponent(state.site)}/walk?limit=${params.get("limit") || 400}`);
    await replay(w.scans);
  }

  async function follow(sessionId) {  // show a session fed by another client (e.g. `dungeon scan --follow`)
    let seen = 0;
    for (;;) {
      try {
        const t = await api(`/sites/${encodeURIComponent(state.site)}/sessions/${sessionId}`);
        for (; seen < t.track.length; seen++) showDot(t.track[seen], seen, null);
        setStatus(`following session ${sessionId.slice(0, 6)}…: ${t.scans} scans`);
      } catch (err) { setStatus("error: " + err.message); }
      await sleep(1000);
    }
  }

  $("site").addEventListener("change", () => loadSite($("site").value).catch((e) => setStatus("error: " + e.message)));
  $("floor").addEventListener("change", () => selectFloor(Number($("floor").value)));
  $("replay").addEventListener("click", () => replaySite().catch((e) => setStatus("error: " + e.message)));
  $("stop").addEventListener("click", () => { state.stop = true; });
  $("trace").addEventListener("change", async () => {
    const f = $("trace").files[0];
    if (!f) return;
    try {
      const data = JSON.parse(await f.text());
      await replay(Array.isArray(data) ? data : data.scans);
    } catch (err) { setStatus("bad trace file: " + err.message); }
  });

  (async function init() {
    try {
      const { sites } = await api("/sites");
      if (!sites.length) { setStatus("no sites in the data directory"); return; }
      $("site").innerHTML = sites.map((s) => `<option>${s.name}</option>`).join("");
      const want = params.get("site");
      const site = sites.some((s) => s.name === want) ? want : sites[0].name;
      $("site").value = site;
      await loadSite(site);
      document.body.dataset.ready = "1";
      if (params.get("session")) follow(params.get("session"));
      else if (params.get("replay")) replaySite();
    } catch (err) { setStatus("error: " + err.message); }
  })();
})();
