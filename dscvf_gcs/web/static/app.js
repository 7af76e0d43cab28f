// dscvf-gcs web map: the mission's local ENU frame on a canvas (optional tiles beneath), the fleet from the
// websocket (live) or the run folder's timeline (replay), a time slider over the flight so far.
// window.fleetState exposes what is drawn (tests and scripts read it).
"use strict";

const $ = (id) => document.getElementById(id);
const canvas = $("map");
const ctx = canvas.getContext("2d");

const state = {
  mission: null, info: null, live: false,
  latest: null,            // newest live frame
  timeline: [],            // compact entries (web/snapshot.py compact), oldest first
  index: -1,               // the slider's entry; -1: follow the newest
  follow: true, playing: false,
  events: [],
  view: { cx: 0, cy: 0, mpp: 2.0 },   // centre (ENU m) and metres per CSS pixel
  fitted: false,
  lastTimelineAdd: 0,
  tiles: {},
};

const fleetState = window.fleetState = {
  ready: false, mode: "connecting", framesReceived: 0, frameT: null, displayedT: null, markers: {},
  firstPaintMs: null, paints: 0, frameTimes: [],
};

// ---------------------------------------------------------------------------------------------------- helpers
function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}
function fmt(v, digits, unit) {
  if (v === null || v === undefined || !isFinite(v)) return "–";
  return Number(v).toFixed(digits) + (unit || "");
}
function edgeColour(err, limit) {
  if (err === null || err === undefined) return "rgba(133,147,163,0.35)";
  const x = Math.min(Math.abs(err) / limit, 1.0);
  // green → amber → red
  const stops = [[63, 185, 80], [210, 153, 34], [248, 81, 73]];
  const s = x < 0.5 ? 0 : 1, f = x < 0.5 ? x / 0.5 : (x - 0.5) / 0.5;
  const c = stops[s].map((a, k) => Math.round(a + (stops[s + 1][k] - a) * f));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}
function toScreen(e, n) {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  return [w / 2 + (e - state.view.cx) / state.view.mpp, h / 2 - (n - state.view.cy) / state.view.mpp];
}
function toWorld(x, y) {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  return [state.view.cx + (x - w / 2) * state.view.mpp, state.view.cy - (y - h / 2) * state.view.mpp];
}

// expand a compact timeline entry into the frame shape the renderer draws
function entryFrame(entry) {
  const ac = state.mission.aircraft.map((a, i) => {
    const o = { sysid: a.sysid, colour: a.colour };
    for (const k of ["east_m", "north_m", "course_deg", "vp_east_m", "vp_north_m", "path_error_m",
      "coordination_error", "turn_use", "turn_radius_m", "turn_sign", "link_age_s", "mode", "state"]) {
      o[k] = entry[k] ? entry[k][i] : null;
    }
    for (const k of ["controlled", "avoiding", "episode", "guard"]) o[k] = entry[k] ? !!entry[k][i] : false;
    return o;
  });
  const edges = state.mission.edges.map((e, k) => ({ a: e[0], b: e[1], error: entry.edge_error ? entry.edge_error[k] : null }));
  return { t_s: entry.t_s, aircraft: ac, edges: edges, rows: null };
}
function compact(fr) {
  const e = { t_s: fr.t_s };
  for (const k of ["east_m", "north_m", "course_deg", "vp_east_m", "vp_north_m", "path_error_m",
    "coordination_error", "turn_use", "turn_radius_m", "turn_sign", "link_age_s", "mode", "state"]) {
    e[k] = fr.aircraft.map((a) => a[k]);
  }
  for (const k of ["controlled", "avoiding", "episode", "guard"]) e[k] = fr.aircraft.map((a) => (a[k] ? 1 : 0));
  e.edge_error = fr.edges.map((x) => x.error);
  return e;
}

function displayed() {
  if (state.live && state.follow && state.latest) return state.latest;
  if (!state.timeline.length) return state.latest;
  const i = state.index < 0 ? state.timeline.length - 1 : Math.min(state.index, state.timeline.length - 1);
  return entryFrame(state.timeline[i]);
}

// ---------------------------------------------------------------------------------------------------- view
function fitView() {
  const m = state.mission;
  let xs = [], ys = [];
  for (const p of m.paths) { xs = xs.concat(p.east_m); ys = ys.concat(p.north_m); }
  for (const t of m.towers) {
    xs.push(t.east_m - t.repulsive_radius_m, t.east_m + t.repulsive_radius_m);
    ys.push(t.north_m - t.repulsive_radius_m, t.north_m + t.repulsive_radius_m);
  }
  const fr = displayed();
  if (fr) for (const a of fr.aircraft) if (a.east_m !== null) { xs.push(a.east_m); ys.push(a.north_m); }
  if (!xs.length) { xs = [-500, 500]; ys = [-500, 500]; }
  const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  const w = Math.max(canvas.clientWidth, 100), h = Math.max(canvas.clientHeight, 100);
  state.view.cx = (x0 + x1) / 2; state.view.cy = (y0 + y1) / 2;
  state.view.mpp = Math.max((x1 - x0) / (w - 80), (y1 - y0) / (h - 80), 0.05) * 1.08;
  state.fitted = true;
}
function resize() {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = Math.round(canvas.clientWidth * dpr);
  canvas.height = Math.round(canvas.clientHeight * dpr);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
}

// ---------------------------------------------------------------------------------------------------- tiles
// Web-Mercator tiles placed on the local frame (flat around the origin: the mission is ≤ 20 km, validate).
const R_EARTH = 6378137.0;
function lonLatToTile(lon, lat, z) {
  const n = 2 ** z, r = lat * Math.PI / 180;
  return [(lon + 180) / 360 * n, (1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2 * n];
}
function tileToLonLat(x, y, z) {
  const n = 2 ** z;
  return [x / n * 360 - 180, Math.atan(Math.sinh(Math.PI * (1 - 2 * y / n))) * 180 / Math.PI];
}
function lonLatToEnu(lon, lat) {
  const o = state.mission.origin;
  return [(lon - o.lon_deg) * Math.PI / 180 * R_EARTH * Math.cos(o.lat_deg * Math.PI / 180),
    (lat - o.lat_deg) * Math.PI / 180 * R_EARTH];
}
function enuToLonLat(e, n) {
  const o = state.mission.origin;
  return [o.lon_deg + e / (R_EARTH * Math.cos(o.lat_deg * Math.PI / 180)) * 180 / Math.PI,
    o.lat_deg + n / R_EARTH * 180 / Math.PI];
}
function drawTiles() {
  const url = state.info && state.info.tiles_url;
  if (!url) return;
  const o = state.mission.origin;
  const mppZ0 = 2 * Math.PI * R_EARTH * Math.cos(o.lat_deg * Math.PI / 180) / 256;
  const z = Math.max(0, Math.min(19, Math.round(Math.log2(mppZ0 / state.view.mpp))));
  const [w0, n0] = toWorld(0, canvas.clientHeight), [w1, n1] = toWorld(canvas.clientWidth, 0);
  const [lonA, latA] = enuToLonLat(w0, n0), [lonB, latB] = enuToLonLat(w1, n1);
  const [tx0, ty1] = lonLatToTile(lonA, latA, z), [tx1, ty0] = lonLatToTile(lonB, latB, z);
  for (let tx = Math.floor(tx0); tx <= Math.floor(tx1); tx++) {
    for (let ty = Math.floor(ty0); ty <= Math.floor(ty1); ty++) {
      const key = `${z}/${tx}/${ty}`;
      let img = state.tiles[key];
      if (!img) {
        img = state.tiles[key] = new Image();
        img.onload = () => schedule();
        img.src = url.replace("{z}", z).replace("{x}", tx).replace("{y}", ty);
      }
      if (!img.complete || !img.naturalWidth) continue;
      const [lo0, la0] = tileToLonLat(tx, ty, z), [lo1, la1] = tileToLonLat(tx + 1, ty + 1, z);
      const [e0, nn0] = lonLatToEnu(lo0, la0), [e1, nn1] = lonLatToEnu(lo1, la1);
      const [x0, y0] = toScreen(e0, nn0), [x1, y1] = toScreen(e1, nn1);
      ctx.globalAlpha = 0.55;
      ctx.drawImage(img, x0, y0, x1 - x0, y1 - y0);
      ctx.globalAlpha = 1;
    }
  }
}

// ---------------------------------------------------------------------------------------------------- drawing
function drawGrid() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  const target = state.view.mpp * 120;
  const step = [10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000].find((s) => s >= target) || 20000;
  const [e0, n0] = toWorld(0, h), [e1, n1] = toWorld(w, 0);
  ctx.lineWidth = 1;
  ctx.font = "10px DejaVu Sans Mono, monospace";
  ctx.fillStyle = "#4a5665";
  for (let e = Math.ceil(e0 / step) * step; e <= e1; e += step) {
    const [x] = toScreen(e, 0);
    ctx.strokeStyle = e === 0 ? "#2f3b49" : "#1b232c";
    ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, h); ctx.stroke();
    ctx.fillText(`${e} m`, x + 3, h - 24);
  }
  for (let n = Math.ceil(n0 / step) * step; n <= n1; n += step) {
    const [, y] = toScreen(0, n);
    ctx.strokeStyle = n === 0 ? "#2f3b49" : "#1b232c";
    ctx.beginPath(); ctx.moveTo(0, y); ctx.lineTo(w, y); ctx.stroke();
    ctx.fillText(`${n} m`, 4, y - 3);
  }
  $("scale").textContent = `grid ${step} m · ${state.view.mpp.toFixed(2)} m/px · ENU about ` +
    `${state.mission.origin.lat_deg.toFixed(5)}, ${state.mission.origin.lon_deg.toFixed(5)}`;
}
function circle(e, n, r_m) {
  const [x, y] = toScreen(e, n);
  ctx.beginPath(); ctx.arc(x, y, Math.max(r_m / state.view.mpp, 0.5), 0, 2 * Math.PI);
}
function drawMission() {
  const m = state.mission;
  ctx.setLineDash([7, 5]); ctx.lineWidth = 1.6; ctx.strokeStyle = "#8b98a8";
  for (const p of m.paths) {
    ctx.beginPath();
    p.east_m.forEach((e, k) => { const [x, y] = toScreen(e, p.north_m[k]); k ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
    if (p.closed) ctx.closePath();
    ctx.stroke();
  }
  ctx.setLineDash([]);
  for (const t of m.towers) {
    circle(t.east_m, t.north_m, t.repulsive_radius_m);
    ctx.fillStyle = "rgba(210,153,34,0.06)"; ctx.fill();
    ctx.setLineDash([6, 4]); ctx.strokeStyle = "#d29922"; ctx.lineWidth = 1.4; ctx.stroke(); ctx.setLineDash([]);
    circle(t.east_m, t.north_m, t.safety_radius_m);
    ctx.strokeStyle = "#f85149"; ctx.lineWidth = 1.6; ctx.stroke();
    circle(t.east_m, t.north_m, t.radius_m);
    ctx.fillStyle = "#a33a3a"; ctx.fill();
    const [x, y] = toScreen(t.east_m, t.north_m);
    ctx.fillStyle = "#f0c8c8"; ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "center";
    ctx.fillText(t.name, x, y + 4); ctx.textAlign = "left";
  }
}
const TRAIL_GAP_S = 5.0;
function drawTrails(tNow, fr) {
  const tl = state.timeline;
  if (!tl.length) return;
  const n = state.mission.aircraft.length;
  const span = 90.0;          // vehicle seconds of trail
  let k1 = tl.length - 1;
  while (k1 > 0 && tl[k1].t_s > tNow) k1--;
  let k0 = k1;
  while (k0 > 0 && tl[k0 - 1].t_s >= tNow - span) k0--;
  ctx.lineWidth = 1.6;
  for (let i = 0; i < n; i++) {
    ctx.strokeStyle = state.mission.aircraft[i].colour;
    ctx.globalAlpha = 0.55;
    ctx.beginPath();
    let pen = false;
    for (let k = k0; k <= k1; k++) {
      const e = tl[k].east_m[i], nn = tl[k].north_m[i];
      // a gap in the recording (no position, or more than TRAIL_GAP_S between entries) breaks the trail
      if (e === null || nn === null || (k > k0 && tl[k].t_s - tl[k - 1].t_s > TRAIL_GAP_S)) { pen = false; }
      if (e === null || nn === null) continue;
      const [x, y] = toScreen(e, nn);
      pen ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
      pen = true;
    }
    const a = fr.aircraft[i];                 // on to where the aircraft is drawn
    if (pen && a && a.east_m !== null) { const [x, y] = toScreen(a.east_m, a.north_m); ctx.lineTo(x, y); }
    ctx.stroke();
  }
  ctx.globalAlpha = 1;
}
function drawFleet(fr) {
  const m = state.mission;
  const bySysid = {};
  for (const a of fr.aircraft) bySysid[a.sysid] = a;
  // graph edges, coloured by their coordination error
  ctx.lineWidth = 2;
  for (const e of fr.edges) {
    const a = bySysid[e.a], b = bySysid[e.b];
    if (!a || !b || a.east_m === null || b.east_m === null) continue;
    const [x0, y0] = toScreen(a.east_m, a.north_m), [x1, y1] = toScreen(b.east_m, b.north_m);
    ctx.strokeStyle = edgeColour(e.error, m.coordination_limit);
    ctx.setLineDash(e.error === null ? [3, 4] : []);
    ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
  }
  ctx.setLineDash([]);
  const markers = {};
  for (const a of fr.aircraft) {
    // virtual point f(w) and the leash to it
    if (a.vp_east_m !== null && a.controlled) {
      const [vx, vy] = toScreen(a.vp_east_m, a.vp_north_m);
      if (a.east_m !== null) {
        const [x, y] = toScreen(a.east_m, a.north_m);
        ctx.strokeStyle = a.colour; ctx.globalAlpha = 0.5; ctx.lineWidth = 1; ctx.setLineDash([2, 3]);
        ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(vx, vy); ctx.stroke(); ctx.setLineDash([]); ctx.globalAlpha = 1;
      }
      ctx.beginPath(); ctx.arc(vx, vy, 5, 0, 2 * Math.PI);
      ctx.strokeStyle = a.colour; ctx.lineWidth = 2; ctx.stroke();
      ctx.beginPath(); ctx.arc(vx, vy, 1.5, 0, 2 * Math.PI); ctx.fillStyle = a.colour; ctx.fill();
    }
    if (a.east_m === null) continue;
    const [x, y] = toScreen(a.east_m, a.north_m);
    const crs = (a.course_deg || 0) * Math.PI / 180;      // compass: clockwise from north
    // turning circle when the command is near the turn limit (ρ = V/ū on the turn's side)
    if (a.turn_use !== null && a.turn_use >= m.near_limit_fraction && a.turn_radius_m) {
      const side = a.turn_sign >= 0 ? 1 : -1;            // ENU u > 0 turns left (CCW)
      const ce = a.east_m + side * a.turn_radius_m * -Math.cos(crs);
      const cn = a.north_m + side * a.turn_radius_m * Math.sin(crs);
      circle(ce, cn, a.turn_radius_m);
      ctx.strokeStyle = a.colour; ctx.globalAlpha = 0.8; ctx.lineWidth = 1.2; ctx.setLineDash([4, 4]); ctx.stroke();
      ctx.setLineDash([]); ctx.globalAlpha = 1;
    }
    if (a.episode || a.guard) {
      ctx.beginPath(); ctx.arc(x, y, 17, 0, 2 * Math.PI);
      ctx.strokeStyle = a.episode ? "#ff9f1c" : "#e052e0"; ctx.lineWidth = 2.5; ctx.stroke();
    }
    // the aircraft: an arrow along its course
    ctx.save();
    ctx.translate(x, y); ctx.rotate(crs);
    ctx.beginPath();
    ctx.moveTo(0, -12); ctx.lineTo(8, 9); ctx.lineTo(0, 5); ctx.lineTo(-8, 9); ctx.closePath();
    const dim = !a.controlled;
    ctx.fillStyle = a.colour; ctx.globalAlpha = dim ? 0.55 : 1; ctx.fill(); ctx.globalAlpha = 1;
    ctx.strokeStyle = a.state === "taken_over" || a.state === "stale" ? "#f85149" : "#0b0f13";
    ctx.lineWidth = a.state === "taken_over" || a.state === "stale" ? 2 : 1.2; ctx.stroke();
    ctx.restore();
    // label: sysid, mode, link age
    const label = `${a.sysid} ${a.mode || "–"}` + (a.link_age_s !== null ? ` ${a.link_age_s.toFixed(2)} s` : "");
    ctx.font = "bold 11px DejaVu Sans Mono, monospace";
    const tw = ctx.measureText(label).width;
    ctx.fillStyle = "rgba(11,15,19,0.78)"; ctx.fillRect(x + 13, y - 22, tw + 8, 15);
    ctx.fillStyle = a.colour; ctx.fillRect(x + 13, y - 22, 3, 15);
    ctx.fillStyle = "#e6edf3"; ctx.fillText(label, x + 19, y - 11);
    if (a.episode || a.guard) {
      ctx.fillStyle = a.episode ? "#ff9f1c" : "#e052e0"; ctx.font = "bold 10px system-ui, sans-serif";
      ctx.fillText(a.episode ? "AVOID" : "GUARD", x + 19, y + 2);
    }
    markers[a.sysid] = { x: x, y: y, east_m: a.east_m, north_m: a.north_m, course_deg: a.course_deg,
      colour: a.colour, mode: a.mode, state: a.state };
  }
  fleetState.markers = markers;
}

function drawTable(fr) {
  const tbody = $("fleet-table").querySelector("tbody");
  const m = state.mission;
  let rows = fr && fr.rows;
  if (!rows && fr) {
    rows = fr.aircraft.map((a) => ({ sysid: a.sysid, state: a.state, mode: a.mode, airspeed_mps: null, roll_deg: null,
      path_error_m: a.path_error_m, coordination_error: a.coordination_error, nearest: "–", link_age_s: a.link_age_s }));
  }
  if (!rows) rows = m.aircraft.map((a) => ({ sysid: a.sysid, state: "–", mode: "–" }));
  const colour = {};
  for (const a of m.aircraft) colour[a.sysid] = a.colour;
  const html = rows.map((r) => {
    const ce = r.coordination_error, pe = r.path_error_m;
    const ceCls = ce !== null && ce !== undefined && Math.abs(ce) > m.coordination_limit ? "bad" : "";
    const ageCls = r.link_age_s > 1.0 ? "bad" : (r.link_age_s > 0.5 ? "warn" : "");
    return `<tr><td><span class="dot" style="background:${colour[r.sysid] || "#888"}"></span>${r.sysid}</td>` +
      `<td class="state-${escapeHtml(r.state)}">${escapeHtml(r.state)}</td><td>${escapeHtml(r.mode || "–")}</td>` +
      `<td>${fmt(r.airspeed_mps, 1, " m/s")}</td><td>${r.roll_deg === null || r.roll_deg === undefined ? "–" :
        (r.roll_deg >= 0 ? "+" : "") + fmt(r.roll_deg, 0, "°")}</td>` +
      `<td>${fmt(pe, 1, " m")}</td><td class="${ceCls}">${ce === null || ce === undefined ? "–" :
        (ce >= 0 ? "+" : "") + fmt(ce, 3)}</td><td>${escapeHtml(r.nearest || "–")}</td>` +
      `<td class="${ageCls}">${fmt(r.link_age_s, 2, " s")}</td></tr>`;
  }).join("");
  if (tbody.innerHTML !== html) tbody.innerHTML = html;
}

const WARN = new Set(["takeover", "telemetry_lost", "other_gcs", "foreign_command", "forward_command",
  "engage_refused", "setpoint_failed", "duplicate_release", "stale_release", "vehicle_refused", "engage_failed"]);
const BAD = new Set(["fatal", "watchdog", "recording_failed"]);
const QUIET = new Set(["position_jump", "setpoints", "limits", "audit", "events_suppressed", "link_signing"]);
function drawEvents(tNow) {
  const list = state.events.filter((e) => !QUIET.has(e.event) &&
    (state.follow || e.vehicle_time_s === undefined || e.vehicle_time_s <= tNow));
  const last = list.slice(-40).reverse();
  const html = last.map((e) => {
    const cls = BAD.has(e.event) ? "bad" : (WARN.has(e.event) ? "warn" : "");
    const t = (e.wall_time_utc || "").slice(11, 19);
    const who = e.sysid !== undefined && e.sysid !== null ? ` #${e.sysid}` : "";
    let detail = e.new ? ` ${e.old || ""}→${e.new}` : (e.mode ? ` ${e.mode}` : (e.reason ? ` ${e.reason}` :
      (e.message ? ` ${e.message}${e.command !== null && e.command !== undefined ? " " + e.command : ""}` :
        (e.error ? ` ${e.error}` : ""))));
    if (detail.length > 64) detail = detail.slice(0, 63) + "…";
    const vt = e.vehicle_time_s !== undefined && e.vehicle_time_s !== null ?
      ` <span class="vt">t ${Number(e.vehicle_time_s).toFixed(1)} s</span>` : "";
    return `<li class="${cls}" title="${escapeHtml(JSON.stringify(e))}"><span class="t">${t}</span>` +
      `<span>${e.event}${who}${escapeHtml(detail)}${vt}</span></li>`;
  }).join("");
  const ol = $("events");
  if (ol.innerHTML !== html) ol.innerHTML = html;
}

function drawHeader(fr) {
  const badge = $("source-badge");
  if (state.live) {
    const stale = !fleetState.lastMessageWall || performance.now() - fleetState.lastMessageWall > 3000;
    badge.textContent = stale ? "live · no data" : (state.follow ? "live" : "live · scrubbing");
    badge.className = "badge " + (stale ? "stale" : "live");
  } else {
    const complete = state.info && state.info.complete;
    badge.textContent = complete ? "replay" : "replay · incomplete";
    badge.className = "badge " + (complete ? "replay" : "incomplete");
  }
  $("clock").textContent = fr ? `t = ${fr.t_s.toFixed(1)} s` : "t = – s";
  if (fr) {
    const engaged = fr.aircraft.filter((a) => a.controlled).length;
    const pe = Math.max(0, ...fr.aircraft.map((a) => (a.path_error_m === null ? 0 : a.path_error_m)));
    const ce = Math.max(0, ...fr.aircraft.map((a) => (a.coordination_error === null ? 0 : Math.abs(a.coordination_error))));
    $("summary").textContent = `engaged ${engaged}/${fr.aircraft.length} · worst path err ${pe.toFixed(1)} m · ` +
      `worst coord err ${ce.toFixed(3)}`;
  }
  $("message").textContent = (state.info && state.info.message) || "";
}

function drawSlider() {
  const s = $("slider");
  const n = state.timeline.length;
  s.max = Math.max(n - 1, 0);
  if (state.follow) s.value = s.max;
  else if (state.index >= 0) s.value = state.index;
  const i = state.follow ? n - 1 : state.index;
  const t = n && i >= 0 ? state.timeline[Math.min(i, n - 1)].t_s : null;
  const t0 = n ? state.timeline[0].t_s : 0, t1 = n ? state.timeline[n - 1].t_s : 0;
  $("slider-time").textContent = t === null ? "–" : `${t.toFixed(1)} / ${t1.toFixed(0)} s` + (t0 ? "" : "");
  $("follow").className = state.follow && state.live ? "on" : "";
  $("follow").style.display = state.live ? "" : "none";
  $("play").textContent = state.playing ? "❚❚" : "▶";
}

let pending = false;
function schedule() {
  if (pending) return;
  pending = true;
  requestAnimationFrame(render);
}
function render() {
  pending = false;
  if (!state.mission) return;
  if (!state.fitted) fitView();
  const w = canvas.clientWidth, h = canvas.clientHeight;
  ctx.fillStyle = "#0f1419"; ctx.fillRect(0, 0, w, h);
  drawTiles();
  drawGrid();
  drawMission();
  const fr = displayed();
  if (fr) {
    drawTrails(fr.t_s, fr);
    drawFleet(fr);
  }
  drawTable(fr);
  drawEvents(fr ? fr.t_s : 0);
  drawHeader(fr);
  drawSlider();
  fleetState.displayedT = fr ? fr.t_s : null;
  fleetState.paints += 1;
  if (fleetState.firstPaintMs === null && (fr || !state.live)) fleetState.firstPaintMs = performance.now();
  fleetState.ready = true;
}

// ---------------------------------------------------------------------------------------------------- data
function onFrame(fr) {
  state.latest = fr;
  fleetState.framesReceived += 1;
  fleetState.frameT = fr.t_s;
  const now = performance.now();
  fleetState.frameTimes.push(now);
  if (fleetState.frameTimes.length > 200) fleetState.frameTimes.shift();
  const last = state.timeline.length ? state.timeline[state.timeline.length - 1].t_s : -Infinity;
  if (fr.t_s > last && now - state.lastTimelineAdd >= 200) {
    state.timeline.push(compact(fr));
    state.lastTimelineAdd = now;
  }
  if (!state.fitted || fleetState.framesReceived === 1) fitView();
}
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws`);
  ws.onmessage = (msg) => {
    const data = JSON.parse(msg.data);
    fleetState.lastMessageWall = performance.now();
    if (data.frame && data.fresh !== false) onFrame(data.frame);
    else if (data.frame && !state.latest) onFrame(data.frame);
    if (data.events && data.events.length) {
      state.events = state.events.concat(data.events).slice(-2000);
    }
    schedule();
  };
  ws.onclose = () => { fleetState.mode = "disconnected"; schedule(); setTimeout(connect, 1000); };
}
async function getJson(path, optional) {
  const r = await fetch(path, { cache: "no-store" });
  if (!r.ok) { if (optional) return null; throw new Error(`${path}: ${r.status}`); }
  return r.json();
}
async function start() {
  // everything the first paint needs, at once (one round trip on loopback); the live frames then come by websocket
  const [info, mission, tl, ev, fleet] = await Promise.all([getJson("/api/info"), getJson("/api/mission"),
    getJson("/api/timeline"), getJson("/api/events"), getJson("/api/fleet", true)]);
  state.info = info; state.mission = mission; state.live = !!info.live;
  fleetState.mode = state.live ? "live" : "replay";
  $("mission-name").textContent = mission.name;
  $("limit-label").textContent = `${(mission.coordination_limit * 180 / Math.PI).toFixed(0)}°`;
  document.title = `dscvf-gcs — ${mission.name}` + (state.live ? " (live)" : " (replay)");
  state.timeline = tl.entries || [];
  state.events = ev.events || [];
  if (!state.live) { state.follow = false; state.index = state.timeline.length - 1; }
  resize();
  if (state.live) {
    fleetState.lastMessageWall = performance.now();
    if (fleet) onFrame(fleet);
    connect();
  }
  fitView();
  render();              // the first paint now, not at the next animation frame
}

// ---------------------------------------------------------------------------------------------------- input
let drag = null;
canvas.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY, cx: state.view.cx, cy: state.view.cy }; });
window.addEventListener("mouseup", () => { drag = null; });
window.addEventListener("mousemove", (e) => {
  if (!drag) return;
  state.view.cx = drag.cx - (e.clientX - drag.x) * state.view.mpp;
  state.view.cy = drag.cy + (e.clientY - drag.y) * state.view.mpp;
  schedule();
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const rect = canvas.getBoundingClientRect();
  const [we, wn] = toWorld(e.clientX - rect.left, e.clientY - rect.top);
  const k = Math.exp(e.deltaY * 0.0015);
  state.view.mpp = Math.min(Math.max(state.view.mpp * k, 0.02), 500);
  const [we2, wn2] = toWorld(e.clientX - rect.left, e.clientY - rect.top);
  state.view.cx += we - we2; state.view.cy += wn - wn2;
  schedule();
}, { passive: false });
canvas.addEventListener("dblclick", () => { fitView(); schedule(); });
$("slider").addEventListener("input", (e) => {
  const i = Number(e.target.value);
  state.index = i;
  state.follow = state.live && i >= state.timeline.length - 1;
  schedule();
});
$("follow").addEventListener("click", () => { state.follow = true; state.index = -1; schedule(); });
$("play").addEventListener("click", () => {
  state.playing = !state.playing;
  if (state.playing && !state.live && state.index >= state.timeline.length - 1) state.index = 0;
  if (state.playing) { state.follow = false; if (state.index < 0) state.index = 0; }
  schedule();
});
let lastTick = performance.now();
function tick(now) {
  if (state.playing && state.timeline.length) {
    const speed = Number($("speed").value);
    const i = Math.max(state.index, 0);
    const t = state.timeline[i].t_s + (now - lastTick) / 1000 * speed;
    let j = i;
    while (j < state.timeline.length - 1 && state.timeline[j + 1].t_s <= t) j++;
    if (j !== i) state.index = j;
    if (j >= state.timeline.length - 1) { state.playing = false; if (state.live) { state.follow = true; state.index = -1; } }
    schedule();
  }
  lastTick = now;
  requestAnimationFrame(tick);
}
requestAnimationFrame(tick);
window.addEventListener("resize", () => { resize(); schedule(); });
setInterval(schedule, 1000);      // the header's "no data" badge ages without new messages
start().catch((err) => { $("message").textContent = `cannot load the map: ${err.message}`; });
