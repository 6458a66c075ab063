// robocog live page: one WebSocket (/api/ws) feeds a 2D map canvas and a side panel.
// No build step, no dependencies. World frame: x right, y up, metres; the canvas maps it
// with view.scale pixels per metre (window.robocog exposes the transform for tests).
// Everything a client or the agent sends is rendered with textContent, never as HTML.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const canvas = $("map");
  const ctx = canvas.getContext("2d");

  const COLORS = {
    grid: "#e6e9ef", gridMajor: "#d3d8e1", gridText: "#8a93a6", wall: "#1d2330",
    laser: "#e11d48", graphEdge: "#d5dce6", graphNode: "#94a3b8", path: "#7c3aed",
    band: "#16a34a", particles: "rgba(15, 23, 42, 0.45)", robot: "#2563eb",
    robotEdge: "#1e3a8a", ellipse: "rgba(37, 99, 235, 0.18)", ellipseEdge: "#1d4ed8",
    truth: "#475569", people: "rgba(234, 88, 12, 0.5)", peopleEdge: "#c2410c",
    goal: "#db2777", trail: "rgba(37, 99, 235, 0.35)", truthTrail: "rgba(71, 85, 105, 0.3)",
  };
  const TOKEN_KEY = "robocog.token";
  const MAX_EVENTS = 80;
  const TRAIL = 900;

  const state = {
    map: null, world: {}, status: null, frame: null, graph: null, graphTag: null,
    evaluation: false, radius: 0.3, events: [], pendingGoal: null, trail: [], truthTrail: [],
    frameTimes: [], latencyMs: null, readsNeedToken: false, connected: false,
    drawn: { robot: null, frames: 0 },
  };
  const view = { scale: 50, ox: 0, oy: 0, width: 0, height: 0, dpr: 1 };
  const toCanvas = (x, y) => [view.ox + view.scale * x, view.oy - view.scale * y];
  const toWorld = (cx, cy) => [(cx - view.ox) / view.scale, (view.oy - cy) / view.scale];
  window.robocog = { view, state, toCanvas, toWorld, colors: COLORS };

  // -- formatting ------------------------------------------------------------------------

  const fmt = (v, digits = 2) => (v === null || v === undefined || Number.isNaN(v) ? "—" : Number(v).toFixed(digits));
  const deg = (rad) => (rad * 180) / Math.PI;
  const setText = (id, text) => { const el = $(id); if (el.textContent !== text) el.textContent = text; };
  const el = (tag, className, text) => {
    const node = document.createElement(tag);
    if (className) node.className = className;
    if (text !== undefined) node.textContent = text;
    return node;
  };

  // -- token & control -------------------------------------------------------------------

  function takeFragmentToken() {
    const match = location.hash.match(/token=([^&]+)/);
    if (match) {
      sessionStorage.setItem(TOKEN_KEY, decodeURIComponent(match[1]));
      history.replaceState(null, "", location.pathname + location.search);
    }
  }
  const token = () => sessionStorage.getItem(TOKEN_KEY);
  function askToken(message) {
    const value = window.prompt(message || "Control token (robocog printed it at start):", "");
    if (value && value.trim()) {
      sessionStorage.setItem(TOKEN_KEY, value.trim());
      updateTokenButton();
      return value.trim();
    }
    return null;
  }
  function updateTokenButton() { $("btn-token").textContent = token() ? "token ✓" : "set token"; }

  function showResult(text, bad = false) {
    const result = $("control-result");
    result.textContent = text;
    result.style.color = bad ? "var(--bad)" : "";
    const toast = $("toast");
    toast.textContent = text;
    toast.className = "overlay" + (bad ? " bad" : "");
    toast.hidden = false;
    clearTimeout(showResult.timer);
    showResult.timer = setTimeout(() => { toast.hidden = true; }, 3500);
  }

  async function control(path, body) {
    let secret = token() || askToken();
    if (!secret) { showResult("no token given: nothing sent", true); return null; }
    for (let attempt = 0; attempt < 2; attempt += 1) {
      let response;
      try {
        response = await fetch(path, {
          method: "POST",
          headers: { "Content-Type": "application/json", Authorization: "Bearer " + secret },
          body: JSON.stringify(body || {}),
        });
      } catch (error) {
        showResult("network error: " + error, true);
        return null;
      }
      const reply = await response.json().catch(() => ({}));
      if (response.status === 401 && attempt === 0) {
        sessionStorage.removeItem(TOKEN_KEY);
        updateTokenButton();
        secret = askToken("Token refused (" + (reply.reason || "401") + "). Control token:");
        if (!secret) return null;
        continue;
      }
      if (!response.ok) {
        showResult(response.status + ": " + (reply.reason || response.statusText), true);
        return null;
      }
      return reply;
    }
    return null;
  }

  const round3 = (v) => Math.round(v * 1000) / 1000;

  canvas.addEventListener("click", async (event) => {
    const rect = canvas.getBoundingClientRect();
    const [x, y] = toWorld(event.clientX - rect.left, event.clientY - rect.top);
    const goal = { x: round3(x), y: round3(y) };
    state.pendingGoal = goal;
    requestDraw();
    const reply = await control("/api/goal", goal);
    if (reply) {
      showResult("goal (" + fmt(goal.x) + ", " + fmt(goal.y) + ") m sent as " + reply.event.id);
    } else {
      state.pendingGoal = null;
      requestDraw();
    }
  });
  canvas.addEventListener("mousemove", (event) => {
    const rect = canvas.getBoundingClientRect();
    const [x, y] = toWorld(event.clientX - rect.left, event.clientY - rect.top);
    setText("cursor", "x " + fmt(x) + " m   y " + fmt(y) + " m");
  });
  canvas.addEventListener("mouseleave", () => setText("cursor", ""));
  $("btn-stop").addEventListener("click", async () => {
    if (await control("/api/stop", { reason: "web page" })) showResult("stop sent");
  });
  $("btn-resume").addEventListener("click", async () => {
    if (await control("/api/resume", { reason: "web page" })) showResult("resume sent");
  });
  $("btn-token").addEventListener("click", () => { askToken(); });

  // -- view ------------------------------------------------------------------------------

  function fitView() {
    const wrap = canvas.parentElement;
    view.dpr = window.devicePixelRatio || 1;
    view.width = wrap.clientWidth;
    view.height = wrap.clientHeight;
    canvas.width = Math.round(view.width * view.dpr);
    canvas.height = Math.round(view.height * view.dpr);
    const [xmin, ymin, xmax, ymax] = state.map ? state.map.bounds : [0, 0, 10, 7];
    const margin = 0.6;
    const spanX = xmax - xmin + 2 * margin;
    const spanY = ymax - ymin + 2 * margin;
    view.scale = Math.max(5, Math.min(view.width / spanX, view.height / spanY));
    view.ox = view.width / 2 - view.scale * (xmin + xmax) / 2;
    view.oy = view.height / 2 + view.scale * (ymin + ymax) / 2;
    requestDraw();
  }
  new ResizeObserver(fitView).observe(canvas.parentElement);

  // -- drawing ---------------------------------------------------------------------------

  let drawQueued = false;
  function requestDraw() {
    if (!drawQueued) { drawQueued = true; requestAnimationFrame(draw); }
  }

  function polyline(points, color, width, dash) {
    if (!points || points.length < 2) return;
    ctx.beginPath();
    points.forEach(([x, y], i) => { const [cx, cy] = toCanvas(x, y); if (i) ctx.lineTo(cx, cy); else ctx.moveTo(cx, cy); });
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash || []);
    ctx.stroke(); ctx.setLineDash([]);
  }

  function drawGrid() {
    const [x0, y1] = toWorld(0, 0);
    const [x1, y0] = toWorld(view.width, view.height);
    const minor = view.scale > 60 ? 0.25 : 0.5;
    ctx.lineWidth = 1;
    for (let x = Math.ceil(x0 / minor) * minor; x <= x1; x += minor) {
      const major = Math.abs(x - Math.round(x)) < 1e-6;
      const [cx] = toCanvas(x, 0);
      ctx.strokeStyle = major ? COLORS.gridMajor : COLORS.grid;
      ctx.beginPath(); ctx.moveTo(Math.round(cx) + 0.5, 0); ctx.lineTo(Math.round(cx) + 0.5, view.height); ctx.stroke();
    }
    for (let y = Math.ceil(y0 / minor) * minor; y <= y1; y += minor) {
      const major = Math.abs(y - Math.round(y)) < 1e-6;
      const [, cy] = toCanvas(0, y);
      ctx.strokeStyle = major ? COLORS.gridMajor : COLORS.grid;
      ctx.beginPath(); ctx.moveTo(0, Math.round(cy) + 0.5); ctx.lineTo(view.width, Math.round(cy) + 0.5); ctx.stroke();
    }
    ctx.fillStyle = COLORS.gridText;
    ctx.font = "11px system-ui, sans-serif";
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    for (let x = Math.ceil(x0); x <= x1; x += 1) {
      const [cx] = toCanvas(x, 0);
      if (cx > 40 && cx < view.width - 20) ctx.fillText(x + " m", cx, 4);
    }
    ctx.textAlign = "left"; ctx.textBaseline = "middle";
    for (let y = Math.ceil(y0); y <= y1; y += 1) {
      const [, cy] = toCanvas(0, y);
      if (cy > 20 && cy < view.height - 10) ctx.fillText(y + " m", 4, cy);
    }
    // world origin axes: x red, y green, 0.5 m
    const [ox, oy] = toCanvas(0, 0);
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#ef4444"; ctx.beginPath(); ctx.moveTo(ox, oy); ctx.lineTo(ox + 0.5 * view.scale, oy); ctx.stroke();
    ctx.strokeStyle = "#22c55e"; ctx.beginPath(); ctx.moveTo(ox, oy); ctx.lineTo(ox, oy - 0.5 * view.scale); ctx.stroke();
  }

  function drawScaleBar() {
    const metres = view.scale > 250 ? 0.5 : view.scale > 25 ? 1 : 5;
    const x = 14, y = view.height - 34, w = metres * view.scale;
    ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(x - 6, y - 16, w + 12, 26);
    ctx.strokeStyle = COLORS.wall; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(x, y - 4); ctx.lineTo(x, y + 4); ctx.moveTo(x, y); ctx.lineTo(x + w, y);
    ctx.moveTo(x + w, y - 4); ctx.lineTo(x + w, y + 4); ctx.stroke();
    ctx.fillStyle = COLORS.wall; ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.textBaseline = "bottom";
    ctx.fillText(metres + " m", x + w / 2, y - 4);
  }

  function drawWalls() {
    if (!state.map) return;
    ctx.strokeStyle = COLORS.wall; ctx.lineCap = "round";
    ctx.lineWidth = Math.max(2, state.map.wall_thickness_m * view.scale);
    ctx.beginPath();
    for (const [x1, y1, x2, y2] of state.map.segments) {
      const [a, b] = toCanvas(x1, y1); const [c, d] = toCanvas(x2, y2);
      ctx.moveTo(a, b); ctx.lineTo(c, d);
    }
    ctx.stroke(); ctx.lineCap = "butt";
  }

  function drawGraph() {
    const graph = state.graph;
    if (!graph || !graph.nodes) return;
    ctx.strokeStyle = COLORS.graphEdge; ctx.lineWidth = 1; ctx.beginPath();
    for (const [i, j] of graph.edges) {
      const p = graph.nodes[i], q = graph.nodes[j];
      if (!p || !q) continue;
      const [a, b] = toCanvas(p[0], p[1]); const [c, d] = toCanvas(q[0], q[1]);
      ctx.moveTo(a, b); ctx.lineTo(c, d);
    }
    ctx.stroke();
    ctx.fillStyle = COLORS.graphNode;
    for (const p of graph.nodes) { const [cx, cy] = toCanvas(p[0], p[1]); ctx.fillRect(cx - 1.5, cy - 1.5, 3, 3); }
  }

  function drawGoal(goal, solid) {
    if (!goal) return;
    const [cx, cy] = toCanvas(goal.x, goal.y);
    const r = Math.max(6, state.radius * view.scale * 0.6);
    ctx.strokeStyle = COLORS.goal; ctx.lineWidth = 2; ctx.setLineDash(solid ? [] : [4, 3]);
    ctx.beginPath(); ctx.arc(cx, cy, r, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
    ctx.beginPath(); ctx.moveTo(cx - r * 0.6, cy); ctx.lineTo(cx + r * 0.6, cy);
    ctx.moveTo(cx, cy - r * 0.6); ctx.lineTo(cx, cy + r * 0.6); ctx.stroke();
  }

  function drawParticles(particles) {
    if (!particles) return;
    ctx.strokeStyle = COLORS.particles; ctx.fillStyle = COLORS.particles; ctx.lineWidth = 1;
    ctx.beginPath();
    for (const [x, y, yaw] of particles) {
      const [cx, cy] = toCanvas(x, y);
      ctx.moveTo(cx, cy); ctx.lineTo(cx + 7 * Math.cos(yaw), cy - 7 * Math.sin(yaw));
      ctx.fillRect(cx - 1, cy - 1, 2, 2);
    }
    ctx.stroke();
  }

  function drawBand(band) {
    if (!band) return;
    polyline(band, COLORS.band, 3);
    ctx.fillStyle = COLORS.band;
    for (const [x, y] of band) { const [cx, cy] = toCanvas(x, y); ctx.beginPath(); ctx.arc(cx, cy, 3, 0, 2 * Math.PI); ctx.fill(); }
  }

  function drawLaser(points) {
    if (!points) return;
    ctx.fillStyle = COLORS.laser;
    const s = Math.max(2, Math.min(3.5, view.scale * 0.03));
    for (const [x, y] of points) { const [cx, cy] = toCanvas(x, y); ctx.fillRect(cx - s / 2, cy - s / 2, s, s); }
  }

  function drawTables() {
    if (!state.map || !state.map.tables) return;
    for (const t of state.map.tables) {
      const [cx, cy] = toCanvas(t.center[0], t.center[1]);
      ctx.save(); ctx.translate(cx, cy); ctx.rotate(-t.yaw);
      ctx.fillStyle = "rgba(158, 128, 92, 0.35)"; ctx.strokeStyle = "#8b6b47"; ctx.lineWidth = 1.5;
      const w = t.size[0] * view.scale, d = t.size[1] * view.scale;
      ctx.fillRect(-w / 2, -d / 2, w, d); ctx.strokeRect(-w / 2, -d / 2, w, d);
      ctx.restore();
    }
  }

  function drawObjects(truthObjects, manipulation) {
    const r = 0.035 * view.scale;
    for (const o of truthObjects || []) {  // the truth, as a ghost
      const [cx, cy] = toCanvas(o.x, o.y);
      ctx.beginPath(); ctx.arc(cx, cy, Math.max(3, r), 0, 2 * Math.PI);
      ctx.strokeStyle = "#b91c1c"; ctx.setLineDash([2, 2]); ctx.lineWidth = 1.5; ctx.stroke(); ctx.setLineDash([]);
    }
    const seen = manipulation && manipulation.seen && manipulation.seen.world;
    if (seen) {  // the robot's belief of it
      const [cx, cy] = toCanvas(seen[0], seen[1]);
      ctx.beginPath(); ctx.arc(cx, cy, Math.max(3, r), 0, 2 * Math.PI);
      ctx.fillStyle = "rgba(220, 38, 38, 0.8)"; ctx.fill();
    }
  }

  function renderManipulation(manipulation, camera) {
    if (manipulation) setText("arm-phase", manipulation.arm_phase || "—");
    const jpeg = camera && camera.jpeg_base64;
    const img = $("head-camera");
    if (jpeg && img.dataset.src !== jpeg) {
      img.dataset.src = jpeg;
      img.src = "data:image/jpeg;base64," + jpeg; img.hidden = false;
    }
  }

  function drawPeople(people) {
    if (!people) return;
    const radii = state.world.people_radius_m || [];
    people.forEach(([x, y], i) => {
      const [cx, cy] = toCanvas(x, y);
      ctx.beginPath(); ctx.arc(cx, cy, (radii[i] || 0.25) * view.scale, 0, 2 * Math.PI);
      ctx.fillStyle = COLORS.people; ctx.fill();
      ctx.strokeStyle = COLORS.peopleEdge; ctx.lineWidth = 1.5; ctx.setLineDash([3, 3]); ctx.stroke(); ctx.setLineDash([]);
    });
  }

  function drawTracks(tracks) {
    // the tracker's view: a ring per track, an arrow for 1 s of its velocity when it walks
    if (!tracks) return;
    for (const [id, x, y, vx, vy, moving] of tracks) {
      const [cx, cy] = toCanvas(x, y);
      ctx.strokeStyle = moving ? COLORS.peopleEdge : COLORS.truth; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc(cx, cy, 0.25 * view.scale, 0, 2 * Math.PI); ctx.stroke();
      if (moving) {
        const [ex, ey] = toCanvas(x + vx, y + vy);
        ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(ex, ey); ctx.stroke();
      }
      ctx.fillStyle = COLORS.truth; ctx.font = "10px sans-serif"; ctx.fillText(String(id), cx + 4, cy - 4);
    }
  }

  function drawGhost(pose) {
    if (!pose) return;
    const [cx, cy] = toCanvas(pose[0], pose[1]);
    const r = state.radius * view.scale;
    ctx.strokeStyle = COLORS.truth; ctx.lineWidth = 1.5; ctx.setLineDash([5, 4]);
    ctx.beginPath(); ctx.arc(cx, cy, r, 0, 2 * Math.PI); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(cx + r * Math.cos(pose[2]), cy - r * Math.sin(pose[2])); ctx.stroke();
    ctx.setLineDash([]);
  }

  function drawBelief(belief) {
    if (!belief) return;
    const [x, y, yaw] = belief.pose;
    const [cx, cy] = toCanvas(x, y);
    const r = state.radius * view.scale;
    // the robot: an oriented disc with a nose
    ctx.beginPath(); ctx.arc(cx, cy, r, 0, 2 * Math.PI);
    ctx.fillStyle = COLORS.robot; ctx.fill();
    ctx.strokeStyle = COLORS.robotEdge; ctx.lineWidth = 1.5; ctx.stroke();
    const c = Math.cos(yaw), s = Math.sin(yaw);
    ctx.beginPath();
    ctx.moveTo(cx + r * 1.25 * c, cy - r * 1.25 * s);
    ctx.lineTo(cx + r * 0.55 * c - r * 0.35 * s, cy - (r * 0.55 * s + r * 0.35 * c));
    ctx.lineTo(cx + r * 0.55 * c + r * 0.35 * s, cy - (r * 0.55 * s - r * 0.35 * c));
    ctx.closePath(); ctx.fillStyle = "#ffffff"; ctx.fill();
    ctx.strokeStyle = COLORS.robotEdge; ctx.lineWidth = 1; ctx.stroke();
    // 2-sigma position ellipse, and the 2-sigma heading wedge
    const e = belief.ellipse_2sigma;
    if (e) {
      ctx.beginPath();
      ctx.ellipse(cx, cy, Math.max(1, e.a * view.scale), Math.max(1, e.b * view.scale), -e.angle, 0, 2 * Math.PI);
      ctx.fillStyle = COLORS.ellipse; ctx.fill();
      ctx.strokeStyle = COLORS.ellipseEdge; ctx.lineWidth = 1.5; ctx.stroke();
    }
    const sYaw = belief.sigma ? 2 * belief.sigma[2] : 0;
    if (sYaw > 0.005) {
      const wedge = Math.min(Math.PI, sYaw);
      ctx.beginPath(); ctx.moveTo(cx, cy);
      ctx.arc(cx, cy, r * 1.7, -yaw - wedge, -yaw + wedge);
      ctx.closePath(); ctx.fillStyle = "rgba(37, 99, 235, 0.12)"; ctx.fill();
    }
    state.drawn.robot = [cx, cy];
  }

  function draw() {
    drawQueued = false;
    ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    ctx.fillStyle = "#fbfbfd"; ctx.fillRect(0, 0, view.width, view.height);
    drawGrid();
    drawGraph();
    const frame = state.frame || {};
    const status = state.status || {};
    polyline(state.truthTrail, COLORS.truthTrail, 1.5, [2, 3]);
    polyline(state.trail, COLORS.trail, 2);
    drawWalls();
    polyline(frame.path || status.path, COLORS.path, 2, [7, 5]);
    drawBand(frame.band || status.band);
    const goal = frame.goal || status.goal;
    drawGoal(goal, goal && goal.source === "planner");
    if (state.pendingGoal && (!goal || goal.x !== state.pendingGoal.x || goal.y !== state.pendingGoal.y)) drawGoal(state.pendingGoal, false);
    drawTables();
    drawObjects(frame.objects || status.objects, frame.manipulation || status.manipulation);
    renderManipulation(frame.manipulation || status.manipulation, frame.camera || status.camera);
    const truth = frame.truth || status.truth;
    if (truth) drawPeople(truth.people);
    drawTracks(frame.tracks || status.tracks);
    drawLaser(frame.scan);
    drawBelief(frame.belief || status.belief);
    drawParticles(frame.particles);
    if (truth) drawGhost(truth.pose);
    drawScaleBar();
    state.drawn.frames += 1;
  }

  // -- panel -----------------------------------------------------------------------------

  function renderTime(time) {
    if (!time) return;
    setText("sim-time", fmt(time.sim_s, 1) + " s");
    setText("rtf", time.rtf === null ? "—" : fmt(time.rtf, 2));
    $("paused").hidden = !time.paused;
  }

  function renderPose(belief, truth, controller) {
    if (belief) {
      const [x, y, yaw] = belief.pose;
      setText("belief-pose", "x " + fmt(x) + "  y " + fmt(y) + " m   " + fmt(deg(yaw), 1) + "°");
      const [sx, sy, syaw] = belief.sigma;
      setText("belief-sigma", "x " + fmt(sx * 100, 1) + "  y " + fmt(sy * 100, 1) + " cm   " + fmt(deg(syaw), 2) + "°");
    }
    if (truth && truth.pose) {
      const [x, y, yaw] = truth.pose;
      setText("truth-pose", "x " + fmt(x) + "  y " + fmt(y) + " m   " + fmt(deg(yaw), 1) + "°");
      if (truth.error_m !== undefined) setText("truth-error", fmt(truth.error_m * 100, 1) + " cm   " + fmt(deg(truth.yaw_error_rad), 2) + "°");
    }
    if (controller) {
      const cmd = controller.cmd;
      setText("command", cmd ? "vx " + fmt(cmd.vx) + "  vy " + fmt(cmd.vy) + " m/s   wz " + fmt(cmd.wz) + " rad/s" : "—");
      setText("controller", controller.state === null || controller.state === undefined ? "—" : String(controller.state));
    }
  }

  function renderNavigation(navigation) {
    if (!navigation) return;
    const loc = navigation.localizer;
    if (loc) {
      const inliers = loc.inlier_fraction === null || loc.inlier_fraction === undefined ? "" : " · inliers " + fmt(loc.inlier_fraction * 100, 0) + " %";
      setText("localizer", String(loc.state) + (loc.confident === false ? " (not confident)" : "") + inliers);
    }
    const planner = navigation.planner;
    if (planner) setText("planner", String(planner.state) + (planner.state !== "ready" && planner.message ? ": " + planner.message : ""));
    const band = navigation.band;
    if (band) {
      const text = !band.active ? (band.done ? "done" : "inactive")
        : band.blocked ? "BLOCKED" + (band.reason ? ": " + band.reason : "")
          : "active · clearance " + fmt(band.min_clearance_m, 2) + " m";
      setText("band", text);
    }
  }

  function renderTask(task, goal, evaluation, outcomes) {
    if (task) {
      const line = $("task-line");
      line.replaceChildren(
        el("b", "", task.kind + " " + (task.index + 1) + "/" + task.count), document.createTextNode(" "),
        el("span", "badge " + String(task.state).replace(/[^a-z]/g, ""), task.state),
        document.createTextNode("  " + (task.progress || "")),
      );
      const match = /(\d+)\s*\/\s*(\d+)/.exec(task.progress || "");
      let done = match ? (Number(match[1]) - (task.state === "done" ? 0 : 1)) / Number(match[2]) : 0;
      if (task.state === "done") done = 1;
      const overall = (task.index + Math.max(0, Math.min(1, done))) / Math.max(1, task.count);
      $("task-bar").style.width = (100 * overall).toFixed(1) + "%";
    }
    setText("goal", goal ? "(" + fmt(goal.x) + ", " + fmt(goal.y) + ") m  · " + goal.source : "—");
    if (evaluation) {
      setText("eval-distance", fmt(evaluation.distance_m) + " m");
      setText("eval-collisions", String(evaluation.collisions));
      setText("eval-clearance", evaluation.min_clearance_m === null ? "—" : fmt(evaluation.min_clearance_m, 3) + " m (min)");
      const loc = evaluation.localization && (evaluation.localization.belief || evaluation.localization);
      if (loc && loc.mean_m !== undefined) setText("eval-loc", "mean " + fmt(loc.mean_m * 100, 1) + " cm, max " + fmt(loc.max_m * 100, 1) + " cm");
    }
    if (outcomes) {
      const list = $("outcomes");
      list.replaceChildren(...outcomes.map((o) => el("li", "", (o.success ? "✓ " : "✗ ") + o.kind + ": " + o.reason + " (" + fmt(o.ended_s - o.started_s, 1) + " s)")));
    }
  }

  function renderActors(actors) {
    if (!actors) return;
    const body = $("actors").tBodies[0];
    const rows = Object.entries(actors).map(([name, s]) => {
      const row = el("tr");
      row.append(
        el("td", "", name),
        el("td", "", fmt(s.rate_hz, 1) + " / " + fmt(s.target_hz, 0)),
        el("td", "", fmt(s.step_ms_p99, 2)),
        el("td", "", String(s.overruns)),
        el("td", "", String(s.restarts)),
      );
      const health = el("td");
      const dot = el("span", "dot h-" + String(s.health).replace(/[^a-z]/g, ""));
      dot.title = s.health + (s.last_error ? ": " + s.last_error : "");
      health.append(dot);
      row.append(health);
      return row;
    });
    body.replaceChildren(...rows);
  }

  function summary(data) {
    const text = JSON.stringify(data);
    return text === "{}" ? "" : text.length > 90 ? text.slice(0, 87) + "…" : text;
  }

  function addEvents(events) {
    if (!events || !events.length) return;
    const list = $("events");
    for (const placeholder of list.querySelectorAll(".placeholder")) placeholder.remove();
    const seen = new Set(state.events.map((e) => e.seq));
    for (const event of events) {
      if (seen.has(event.seq)) continue;
      state.events.push(event);
      const item = el("li", "ev-" + String(event.type).replace(/[^a-zA-Z0-9_-]/g, ""));
      item.append(el("span", "t", fmt(event.stamp, 2) + "s"), el("span", "ty", event.type), document.createTextNode(" " + event.source + " " + summary(event.data)));
      item.title = JSON.stringify(event.data);
      list.prepend(item);
    }
    while (state.events.length > MAX_EVENTS) state.events.shift();
    while (list.children.length > MAX_EVENTS) list.lastChild.remove();
    setText("event-count", "(" + state.events.length + " shown)");
  }

  function pushTrail(belief, truth) {
    if (belief) {
      const last = state.trail[state.trail.length - 1];
      const [x, y] = belief.pose;
      if (!last || Math.hypot(last[0] - x, last[1] - y) > 0.02) state.trail.push([x, y]);
      if (state.trail.length > TRAIL) state.trail.shift();
    }
    if (truth && truth.pose) {
      const last = state.truthTrail[state.truthTrail.length - 1];
      const [x, y] = truth.pose;
      if (!last || Math.hypot(last[0] - x, last[1] - y) > 0.02) state.truthTrail.push([x, y]);
      if (state.truthTrail.length > TRAIL) state.truthTrail.shift();
    }
  }

  // -- connection ------------------------------------------------------------------------

  function setConnection(kind, text) {
    const pill = $("connection");
    pill.className = "pill pill-" + kind;
    pill.textContent = text;
  }

  function onHello(message) {
    state.map = message.map;
    state.world = message.world || {};
    state.status = message.status;
    state.evaluation = !!message.status.scenario.evaluation;
    state.radius = message.status.robot.radius_m;
    document.body.classList.toggle("no-truth", !state.evaluation);
    setText("scenario", message.status.scenario.name + " · seed " + message.status.scenario.seed);
    const s = message.status;
    renderTime(s.time);
    renderPose(s.belief, s.truth, s.controller);
    renderNavigation(s.navigation);
    renderTask(s.task, s.goal, s.eval, s.outcomes);
    renderActors(s.actors);
    state.events = [];  // a new connection may be a new run: event numbers start again
    state.trail = [];
    state.truthTrail = [];
    $("events").replaceChildren();
    addEvents(message.events);
    fitView();
  }

  function onFrame(frame) {
    state.frame = frame;
    state.connected = true;
    const now = performance.now();
    state.frameTimes.push(now);
    while (state.frameTimes.length && now - state.frameTimes[0] > 2000) state.frameTimes.shift();
    pushTrail(frame.belief, frame.truth);
    renderTime(frame.time);
    renderPose(frame.belief, frame.truth, frame.controller);
    renderNavigation(frame.navigation);
    renderTask(frame.task, frame.goal, frame.eval, null);
    if (frame.actors) renderActors(frame.actors);
    addEvents(frame.events);
    if (frame.goal && state.pendingGoal && frame.goal.x === state.pendingGoal.x && frame.goal.y === state.pendingGoal.y) state.pendingGoal = null;
    requestDraw();
  }

  let socket = null;
  let backoff = 500;
  function connect() {
    const protocol = location.protocol === "https:" ? "wss:" : "ws:";
    let url = protocol + "//" + location.host + "/api/ws";
    if (state.readsNeedToken && token()) url += "?token=" + encodeURIComponent(token());
    setConnection("wait", "connecting…");
    socket = new WebSocket(url);
    socket.onopen = () => { backoff = 500; setConnection("on", "live"); };
    socket.onmessage = (message) => {
      let data;
      try { data = JSON.parse(message.data); } catch (error) { return; }
      if (data.type === "hello") onHello(data);
      else if (data.type === "frame") onFrame(data);
      else if (data.type === "pong") state.latencyMs = performance.now() - pingSent;
      else if (data.type === "error") console.warn("robocog ws:", data.reason);
    };
    socket.onclose = (event) => {
      state.connected = false;
      const why = event.code === 1013 ? "dropped (too slow)" : event.code === 1001 ? "run ended" : "disconnected";
      setConnection("off", why + " — retrying");
      setTimeout(connect, backoff);
      backoff = Math.min(backoff * 2, 5000);
    };
  }

  let pingSent = 0;
  setInterval(() => {
    if (socket && socket.readyState === WebSocket.OPEN) {
      pingSent = performance.now();
      socket.send(JSON.stringify({ type: "ping", id: Math.round(pingSent) }));
    }
    if (state.connected) {
      const rate = state.frameTimes.length > 1 ? (state.frameTimes.length - 1) / ((state.frameTimes[state.frameTimes.length - 1] - state.frameTimes[0]) / 1000) : 0;
      const latency = state.latencyMs === null ? "" : " · " + state.latencyMs.toFixed(0) + " ms";
      setConnection("on", "live " + rate.toFixed(1) + " Hz" + latency);
    }
  }, 1000);

  async function pollGraph() {
    try {
      const headers = state.graphTag ? { "If-None-Match": state.graphTag } : {};
      if (state.readsNeedToken && token()) headers.Authorization = "Bearer " + token();
      const response = await fetch("/api/freespace/base", { headers });
      if (response.status === 200) {
        state.graph = await response.json();
        state.graphTag = response.headers.get("ETag");
        requestDraw();
      } else if (response.status === 404) {
        state.graph = null; state.graphTag = null;
      }
    } catch (error) { /* the run may have ended; retry later */ }
  }

  async function start() {
    takeFragmentToken();
    updateTokenButton();
    try {
      const response = await fetch("/api/status", token() ? { headers: { Authorization: "Bearer " + token() } } : {});
      if (response.status === 401) {
        state.readsNeedToken = true;
        if (!token()) askToken("This server needs the token for reading too. Token:");
      }
    } catch (error) { /* connect() reports it */ }
    connect();
    pollGraph();
    setInterval(pollGraph, 5000);
  }

  start();
})();
