// usdexpr edit: drag feature points, see the synthesized expression (paper sec. 13).
// Plain JS, no build step. The server does all the work; this page sends the
// dragged point as soon as no request is in flight, at most one at a time
// (coalescing: the newest position waits while one is answered, older ones are
// dropped), then plays the smooth transition after a release, undo, redo, reset
// or load.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const ed = {
  sid: null, info: null, points: [], pinned: new Set(), selected: -1,
  zoom: 1, busy: 0, version: 0, lastDragMs: null,
};
window.editor = ed;  // for tests and the console

const $ = (id) => document.getElementById(id);

function setBusy(delta) {
  ed.busy += delta;
  document.body.dataset.busy = ed.busy > 0 ? "1" : "0";
}

function status(text, error) {
  const el = $("status");
  el.textContent = text;
  el.className = error ? "error" : "";
}

async function api(path, payload) {
  const opts = payload === undefined ? {} : {
    method: "POST", headers: {"Content-Type": "application/json"},
    body: JSON.stringify(Object.assign({sid: ed.sid}, payload)),
  };
  const resp = await fetch("/api/" + path, opts);
  let data;
  try { data = await resp.json(); } catch (e) { data = {error: resp.statusText}; }
  if (!resp.ok) {
    if (resp.status === 404 && path !== "session" && /session/.test(data.error || "")) {
      status("session expired; reload the page", true);
    }
    throw new Error(data.error || resp.statusText);
  }
  return data;
}

// ---- display --------------------------------------------------------------
function showFrame(frame) {
  if (frame.image) { $("image").src = frame.image; $("overview").src = frame.image; }
  if (frame.points) { ed.points = frame.points; drawHandles(); }
  if (frame.weights) drawWeights(frame.weights);
}

function showState(st) {
  showFrame(st);
  if (st.pinned) ed.pinned = new Set(st.pinned);
  if ("can_undo" in st) { $("undo").disabled = !st.can_undo; $("redo").disabled = !st.can_redo; }
  if ("mirror" in st) $("mirror").checked = st.mirror;
  if ("hold" in st) $("hold").checked = st.hold;
  drawHandles();
  ed.version += 1;
  document.body.dataset.version = String(ed.version);
}

function handleRadius() { return Math.max(ed.info.width, ed.info.height) / 160 / Math.sqrt(ed.zoom); }

function drawHandles() {
  const svg = $("handles");
  const r = handleRadius();
  if (svg.childElementCount !== ed.points.length) {
    svg.textContent = "";
    ed.points.forEach((_, i) => {
      const c = document.createElementNS(SVGNS, "circle");
      c.id = "pt-" + i;
      c.dataset.index = i;
      const t = document.createElementNS(SVGNS, "title");
      t.textContent = i + " " + ed.info.point_names[i];
      c.appendChild(t);
      c.addEventListener("pointerdown", onPointerDown);
      svg.appendChild(c);
    });
  }
  ed.points.forEach((p, i) => {
    const c = svg.children[i];
    c.setAttribute("cx", p[0]); c.setAttribute("cy", p[1]); c.setAttribute("r", r);
    c.setAttribute("stroke-width", r / 3);
    c.classList.toggle("pinned", ed.pinned.has(i));
    c.classList.toggle("selected", i === ed.selected);
    c.classList.toggle("dragging", drag !== null && drag.index === i);
  });
}

function exampleColor(j, m) { return "hsl(" + Math.round(360 * j / Math.max(m, 1)) + ",65%,55%)"; }

function drawWeights(weights) {
  const cv = $("weights"), ctx = cv.getContext("2d");
  const names = Object.keys(weights).sort();
  const rowH = 16, labelW = 110, barW = cv.width - labelW - 4;
  cv.height = Math.max(rowH * names.length + 4, 20);
  ctx.clearRect(0, 0, cv.width, cv.height);
  ctx.font = "11px system-ui, sans-serif";
  ctx.textBaseline = "middle";
  const m = ed.info.example_names.length;
  names.forEach((name, row) => {
    const y = 2 + row * rowH;
    ctx.fillStyle = "#ccc";
    ctx.fillText(name.slice(0, 16), 2, y + rowH / 2);
    let x = labelW;
    weights[name].forEach((w, j) => {
      const wpx = Math.max(0, w) * barW;
      ctx.fillStyle = exampleColor(j, m);
      ctx.fillRect(x, y + 2, wpx, rowH - 4);
      x += wpx;
    });
  });
  // legend: the examples with most total weight
  const total = new Array(m).fill(0);
  names.forEach((n) => weights[n].forEach((w, j) => { total[j] += w; }));
  const top = total.map((w, j) => [w, j]).sort((a, b) => b[0] - a[0]).slice(0, 6).filter((e) => e[0] > 1e-3);
  $("legend").innerHTML = top.map(([w, j]) =>
    '<span><i style="background:' + exampleColor(j, m) + '"></i>' + escapeHtml(ed.info.example_names[j]) +
    " " + (w / names.length).toFixed(2) + "</span>").join("");
}

function escapeHtml(s) { return String(s).replace(/[&<>"']/g, (c) => "&#" + c.charCodeAt(0) + ";"); }

function layoutStage() {
  const view = $("view");
  const fit = Math.min(view.clientWidth / ed.info.width, view.clientHeight / ed.info.height);
  const s = fit * ed.zoom;
  const stage = $("stage");
  stage.style.width = Math.round(ed.info.width * s) + "px";
  stage.style.height = Math.round(ed.info.height * s) + "px";
  $("zoom-value").textContent = ed.zoom.toFixed(1);
  drawHandles();
  drawViewport();
}

function drawViewport() {
  const view = $("view"), stage = $("stage"), box = $("overview-box"), vp = $("viewport");
  const k = box.clientWidth / Math.max(stage.clientWidth, 1);
  vp.style.left = (view.scrollLeft * k) + "px";
  vp.style.top = (view.scrollTop * k) + "px";
  vp.style.width = Math.min(view.clientWidth, stage.clientWidth) * k + "px";
  vp.style.height = Math.min(view.clientHeight, stage.clientHeight) * k + "px";
}

// ---- dragging ---------------------------------------------------------------
let drag = null;        // {index, moved}
let pending = null;     // newest drag position not yet sent
let inflight = false;
let releaseWanted = null;

function imageCoords(ev) {
  const svg = $("handles");
  const pt = svg.createSVGPoint();
  pt.x = ev.clientX; pt.y = ev.clientY;
  const p = pt.matrixTransform(svg.getScreenCTM().inverse());
  return [Math.min(Math.max(p.x, 0), ed.info.width), Math.min(Math.max(p.y, 0), ed.info.height)];
}

function onPointerDown(ev) {
  if (ev.button !== 0) return;
  ev.preventDefault();
  const index = Number(ev.currentTarget.dataset.index);
  if (ev.shiftKey) { togglePin(index); return; }
  if (inflight || releaseWanted || ed.busy > 0) return;  // finish the previous edit first
  drag = {index: index, moved: false, start: imageCoords(ev)};
  ev.currentTarget.setPointerCapture(ev.pointerId);
  ev.currentTarget.addEventListener("pointermove", onPointerMove);
  ev.currentTarget.addEventListener("pointerup", onPointerUp);
  ev.currentTarget.addEventListener("pointercancel", onPointerUp);
  select(index);
}

function onPointerMove(ev) {
  if (!drag) return;
  const [x, y] = imageCoords(ev);
  if (!drag.moved && Math.hypot(x - drag.start[0], y - drag.start[1]) < 0.5) return;
  drag.moved = true;
  drag.last = [x, y];
  ed.points[drag.index] = [x, y];
  drawHandles();
  pending = {index: drag.index, x: x, y: y};
  pump();  // at once when nothing is in flight; else the answer sends the newest position
}

function onPointerUp(ev) {
  const el = ev.currentTarget;
  el.removeEventListener("pointermove", onPointerMove);
  el.removeEventListener("pointerup", onPointerUp);
  el.removeEventListener("pointercancel", onPointerUp);
  if (!drag) return;
  const d = drag;
  drag = null;
  if (!d.moved) { drawHandles(); return; }
  const [x, y] = imageCoords(ev);
  pending = null;
  releaseWanted = {index: d.index, x: x, y: y};
  setBusy(+1);
  pump();
}

async function pump() {
  if (inflight) return;
  if (pending) {
    const req = pending;
    pending = null;
    inflight = true;
    const t0 = performance.now();
    try {
      const r = await api("drag", req);
      if (drag || releaseWanted) {
        showFrame(r);
        if (drag && drag.last) { ed.points[drag.index] = drag.last; drawHandles(); }  // the handle follows the cursor
      }
      ed.lastDragMs = performance.now() - t0;
      status("drag: " + ed.lastDragMs.toFixed(0) + " ms round trip (server " + r.server_ms + " ms, synthesis " +
             r.synthesis_ms + " ms)");
    } catch (e) {
      status(e.message, true);
    } finally {
      inflight = false;
    }
    if (pending || releaseWanted) pump();
    return;
  }
  if (releaseWanted) {
    const req = releaseWanted;
    releaseWanted = null;
    inflight = true;
    try {
      const st = await api("release", req);
      await playTransition(st);
    } catch (e) {
      status(e.message, true);
      try { showState(await api("state", {})); } catch (e2) { /* the status line already says why */ }
    } finally {
      inflight = false;
      setBusy(-1);
    }
  }
}

async function playTransition(st) {
  // intermediate frames between the previously shown and the new geometry
  for (let k = 1; k < (st.frames || 0); k++) {
    const f = await api("transition", {k: k});
    showFrame(f);
  }
  showState(st);
}

// ---- commands -----------------------------------------------------------------
// mode: "transition" (play the change), "state" (show the new state), "none" (no new state)
async function command(path, payload, mode) {
  setBusy(+1);
  try {
    const st = await api(path, payload || {});
    if (mode === "transition" && st.changed !== false) await playTransition(st);
    else if (mode !== "none") showState(st);
    return st;
  } catch (e) {
    status(path + ": " + e.message, true);
    return null;
  } finally {
    setBusy(-1);
  }
}

function select(index) {
  ed.selected = index;
  $("selected").textContent = index < 0 ? "" :
    "point " + index + ": " + ed.info.point_names[index] + (ed.pinned.has(index) ? " (pinned)" : "");
  $("pin").classList.toggle("on", ed.pinned.has(index));
  drawHandles();
}

async function togglePin(index) {
  if (index < 0) { status("select a point first", true); return; }
  setBusy(+1);
  try {
    const r = await api("pin", {index: index, pinned: !ed.pinned.has(index)});
    ed.pinned = new Set(r.pinned);
    select(index);
    ed.version += 1;
    document.body.dataset.version = String(ed.version);
  } catch (e) {
    status(e.message, true);
  } finally {
    setBusy(-1);
  }
}

async function refreshSaved() {
  try {
    const r = await api("saved");
    const sel = $("saved");
    sel.length = 1;
    r.names.forEach((n) => { const o = document.createElement("option"); o.value = n; o.textContent = n; sel.appendChild(o); });
  } catch (e) { status(e.message, true); }
}

function readFileBase64(file) {
  return new Promise((resolve, reject) => {
    const fr = new FileReader();
    fr.onload = () => resolve(String(fr.result).split(",", 2)[1] || "");
    fr.onerror = () => reject(fr.error);
    fr.readAsDataURL(file);
  });
}

function bind() {
  $("undo").onclick = () => command("undo", {}, "transition");
  $("redo").onclick = () => command("redo", {}, "transition");
  $("reset").onclick = () => command("reset", {}, "transition");
  $("pin").onclick = () => togglePin(ed.selected);
  for (const name of ["mirror", "hold"]) {
    $(name).onchange = async (ev) => {
      try { await api(name, {on: ev.target.checked}); } catch (e) { status(e.message, true); }
    };
  }
  $("load").onchange = async (ev) => {
    const file = ev.target.files[0];
    if (!file) return;
    const data = await readFileBase64(file);
    const st = await command("load", {filename: file.name, data: data}, "transition");
    if (st) status("loaded " + file.name);
    ev.target.value = "";
  };
  $("save").onclick = async () => {
    const st = await command("save", {name: $("name").value}, "none");
    if (st) { status("saved " + st.points_file + " and " + st.image_file); refreshSaved(); }
  };
  $("saved").onchange = async (ev) => {
    const name = ev.target.value;
    if (!name) return;
    const st = await command("open", {name: name}, "transition");
    if (st) status("opened " + name);
    ev.target.value = "";
  };
  $("key").onclick = async () => {
    const st = await command("key", {shot: $("shot").value, time: Number($("time").value)}, "none");
    if (st) {
      status("keyed " + st.stage + " @ " + st.time);
      $("time").value = String(st.time + 1);
    }
  };
  $("zoom-in").onclick = () => { ed.zoom = Math.min(ed.zoom * 1.25, 8); layoutStage(); };
  $("zoom-out").onclick = () => { ed.zoom = Math.max(ed.zoom / 1.25, 1); layoutStage(); };
  $("view").addEventListener("scroll", drawViewport);
  $("overview-box").addEventListener("click", (ev) => {
    const box = $("overview-box").getBoundingClientRect(), view = $("view"), stage = $("stage");
    const fx = (ev.clientX - box.left) / box.width, fy = (ev.clientY - box.top) / box.height;
    view.scrollLeft = fx * stage.clientWidth - view.clientWidth / 2;
    view.scrollTop = fy * stage.clientHeight - view.clientHeight / 2;
  });
  window.addEventListener("resize", layoutStage);
  window.addEventListener("keydown", (ev) => {
    if (ev.target.tagName === "INPUT") return;
    if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "z") {
      ev.preventDefault();
      command(ev.shiftKey ? "redo" : "undo", {}, "transition");
    }
  });
}

async function start() {
  try {
    ed.info = await api("subject");
    $("subject").textContent = ed.info.name + " (" + ed.info.layout + ", " + ed.info.width + "x" + ed.info.height + ")";
    const svg = $("handles");
    svg.setAttribute("viewBox", "0 0 " + ed.info.width + " " + ed.info.height);
    svg.setAttribute("preserveAspectRatio", "none");
    const st = await api("session", {});
    ed.sid = st.sid;
    bind();
    showState(st);
    layoutStage();
    refreshSaved();
    status("ready: drag a red point; shift-click pins it");
  } catch (e) {
    status("cannot start: " + e.message, true);
  } finally {
    setBusy(-1);
  }
}

ed.busy = 1;
start();
