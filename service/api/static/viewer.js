// The viewer: pick a sample or a mesh file, orbit with the mouse, see AO, normal and depth side by side.
// Plain JavaScript, no build step, no request to any host but the service that served the page.
"use strict";

const $ = (id) => document.getElementById(id);
const DEG = Math.PI / 180;
const DEBOUNCE_MS = 120; // re-render this long after the last drag step (a render takes ~50-300 ms on a CPU)

const state = {
  source: null, // {sample: name} or {mesh_id: id}
  orbit: null, // {target: [x,y,z], distance, azimuth, elevation} in radians, around target
  up: "y", // the world's up (UP_FRAMES): "z" for a Z-up file, sent as params.up
  bounds: null, // an uploaded mesh's, for framing it again when up changes
  fov: 45,
  inFlight: false,
  again: false, // a render was asked for while one was in flight: send one more with the latest camera
  timer: null,
  renders: 0,
  samples: {},
};

function setStatus(text, kind) {
  const s = $("status");
  s.textContent = text;
  s.dataset.state = kind;
  s.className = kind;
}

function headers() {
  const key = $("apikey").value.trim();
  return key ? { "X-API-Key": key } : {};
}

async function getJSON(path) {
  const r = await fetch(path, { headers: headers() });
  if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
  return r.json();
}

function errorText(status, body) {
  const items = (body && body.detail) || [];
  if (!Array.isArray(items) || !items.length) return `HTTP ${status}`;
  return `HTTP ${status}: ` + items.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
}

// -- camera ------------------------------------------------------------------------------------------------
// The orbit's axes for each up the page offers: the service's own (service/scene/camera.py: up_frame), so
// azimuth 0 is the mesh's front, +z for Y up and -y for Z up.
const UP_FRAMES = {
  y: { right: [1, 0, 0], up: [0, 1, 0], front: [0, 0, 1] },
  z: { right: [1, 0, 0], up: [0, 0, 1], front: [0, -1, 0] },
};
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

function orbitFromLookAt(eye, target) {
  const f = UP_FRAMES[state.up];
  const d = [eye[0] - target[0], eye[1] - target[1], eye[2] - target[2]];
  const distance = Math.hypot(d[0], d[1], d[2]) || 1;
  return {
    target: target.slice(),
    distance,
    azimuth: Math.atan2(dot(d, f.right), dot(d, f.front)),
    elevation: Math.asin(Math.max(-1, Math.min(1, dot(d, f.up) / distance))),
  };
}

function orbitFromBounds(bounds, fov) {
  const [lo, hi] = bounds;
  const target = [0, 1, 2].map((i) => (lo[i] + hi[i]) / 2);
  const r = Math.max(Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2, 1e-9);
  // The bounding sphere just inside the frame (a little margin).
  return { target, distance: (1.1 * r) / Math.sin((fov * DEG) / 2), azimuth: 35 * DEG, elevation: 20 * DEG };
}

function eyeOf(o) {
  const f = UP_FRAMES[state.up];
  const c = Math.cos(o.elevation);
  const [a, b, e] = [c * Math.sin(o.azimuth), c * Math.cos(o.azimuth), Math.sin(o.elevation)];
  return [0, 1, 2].map((i) => o.target[i] + o.distance * (a * f.right[i] + b * f.front[i] + e * f.up[i]));
}

const round = (v) => Math.round(v * 1e5) / 1e5;

// -- the request -------------------------------------------------------------------------------------------
function outputs() {
  return [...document.querySelectorAll("#outputs input:checked")].map((i) => i.value);
}

function params() {
  const size = Number($("size").value);
  const p = { width: size, height: size, blur: $("blur").checked, outputs: outputs() };
  if ($("method").value) p.method = $("method").value; // empty: the service's default (meta.note says which)
  if ($("quality").value) p.quality = $("quality").value;
  if ($("radius").value !== "") p.radius = Number($("radius").value);
  Object.assign(p, state.source);
  if (state.up !== "y") p.up = UP_FRAMES[state.up].up; // the look-at's up, and the ground's if one is asked
  if (state.orbit) {
    p.camera = { eye: eyeOf(state.orbit).map(round), target: state.orbit.target.map(round), fov_y_deg: state.fov };
  }
  return p;
}

async function render() {
  if (!state.source) return;
  if (state.inFlight) {
    state.again = true;
    return;
  }
  state.inFlight = true;
  const p = params();
  $("params").textContent = JSON.stringify(p, null, 1);
  setStatus("rendering…", "rendering");
  try {
    const form = new FormData();
    form.append("params", JSON.stringify(p));
    const r = await fetch("v1/render", { method: "POST", body: form, headers: headers() });
    const body = await r.json().catch(() => null);
    if (!r.ok) {
      setStatus(errorText(r.status, body), "error");
      return;
    }
    show(body);
    state.renders += 1;
    $("status").dataset.renders = String(state.renders);
    const t = body.meta.timings_ms || {};
    const total = Object.values(t).reduce((a, b) => a + b, 0);
    setStatus(`${body.meta.method}, ${body.meta.samples} samples, ${body.meta.triangles} triangles: ` +
      `${total.toFixed(0)} ms on the server`, "done");
  } catch (e) {
    setStatus(`request failed: ${e.message}`, "error");
  } finally {
    state.inFlight = false;
    if (state.again) {
      state.again = false;
      render();
    }
  }
}

function show(body) {
  for (const name of ["ao", "normal", "depth"]) {
    const img = $(name);
    const b64 = body.images[name];
    img.closest("figure").classList.toggle("off", !b64);
    if (b64) img.src = `data:image/png;base64,${b64}`;
    else img.removeAttribute("src");
  }
  const meta = body.meta;
  $("meta").textContent = JSON.stringify({ ...meta, timings_ms: undefined }, null, 1);
  const rows = Object.entries(meta.timings_ms || {});
  const max = Math.max(1e-9, ...rows.map(([, v]) => v));
  $("timings").replaceChildren(
    ...rows.map(([stage, ms]) => {
      const tr = document.createElement("tr");
      const bar = document.createElement("span");
      bar.className = "bar";
      bar.style.width = `${(100 * ms) / max}%`;
      tr.append(cell(stage), cell(ms.toFixed(1)), cell(bar));
      return tr;
    }),
  );
}

function cell(content) {
  const td = document.createElement("td");
  td.append(content);
  return td;
}

function renderSoon() {
  clearTimeout(state.timer);
  state.timer = setTimeout(render, DEBOUNCE_MS);
}

// -- scene choice ------------------------------------------------------------------------------------------
function chooseSample(name) {
  const s = state.samples[name];
  if (!s) return;
  state.source = { sample: name };
  state.bounds = null;
  state.fov = s.camera.fov_y_deg;
  state.orbit = orbitFromLookAt(s.camera.eye, s.camera.target);
  $("radius").placeholder = `default (${s.radius})`;
}

async function uploadMesh(file) {
  setStatus(`uploading ${file.name}…`, "rendering");
  const form = new FormData();
  form.append("mesh", file, file.name);
  const r = await fetch("v1/meshes", { method: "POST", body: form, headers: headers() });
  const body = await r.json().catch(() => null);
  if (!r.ok) {
    setStatus(errorText(r.status, body), "error");
    return false;
  }
  state.source = { mesh_id: body.mesh_id };
  state.bounds = body.bounds;
  state.fov = 45;
  state.orbit = orbitFromBounds(body.bounds, state.fov);
  const [lo, hi] = body.bounds;
  const diag = Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
  $("radius").placeholder = `default (${(0.1 * diag).toPrecision(3)})`;
  let opt = $("sample").querySelector("option[value='']");
  if (!opt) {
    opt = document.createElement("option");
    opt.value = "";
    $("sample").prepend(opt);
  }
  opt.textContent = `${file.name} (${body.triangles} triangles)`;
  $("sample").value = "";
  return true;
}

// -- mouse: drag to orbit, wheel to zoom -------------------------------------------------------------------
function installOrbit() {
  let drag = null;
  for (const img of document.querySelectorAll(".images img")) {
    img.addEventListener("pointerdown", (e) => {
      if (!state.orbit) return;
      drag = { x: e.clientX, y: e.clientY };
      img.setPointerCapture(e.pointerId);
      e.preventDefault();
    });
    img.addEventListener("pointermove", (e) => {
      if (!drag || !state.orbit) return;
      const dx = e.clientX - drag.x;
      const dy = e.clientY - drag.y;
      drag = { x: e.clientX, y: e.clientY };
      state.orbit.azimuth -= dx * 0.01;
      state.orbit.elevation = Math.max(-85 * DEG, Math.min(85 * DEG, state.orbit.elevation + dy * 0.01));
      renderSoon();
    });
    const end = () => {
      drag = null;
    };
    img.addEventListener("pointerup", end);
    img.addEventListener("pointercancel", end);
    img.addEventListener(
      "wheel",
      (e) => {
        if (!state.orbit) return;
        e.preventDefault();
        state.orbit.distance *= Math.exp(Math.sign(e.deltaY) * 0.1);
        renderSoon();
      },
      { passive: false },
    );
  }
}

// -- start -------------------------------------------------------------------------------------------------
function fill(select, values, chosen) {
  for (const v of values) {
    const o = document.createElement("option");
    o.value = o.textContent = v;
    if (v === chosen) o.selected = true;
    select.append(o);
  }
}

async function start() {
  installOrbit();
  $("controls").addEventListener("submit", (e) => {
    e.preventDefault();
    render();
  });
  $("sample").addEventListener("change", () => {
    if ($("sample").value) {
      chooseSample($("sample").value);
      render();
    }
  });
  $("mesh").addEventListener("change", async () => {
    const file = $("mesh").files[0];
    if (file && (await uploadMesh(file))) render();
  });
  $("up").addEventListener("change", () => {
    // An uploaded mesh is framed again about the new axis; a sample's view stays where it is, its orbit
    // re-read about the new axis.
    const eye = state.orbit && eyeOf(state.orbit);
    state.up = $("up").value;
    if (state.bounds) state.orbit = orbitFromBounds(state.bounds, state.fov);
    else if (eye) state.orbit = orbitFromLookAt(eye, state.orbit.target);
    render();
  });
  for (const id of ["method", "quality", "size", "blur"]) $(id).addEventListener("change", render);
  $("outputs").addEventListener("change", render);
  $("apikey").addEventListener("change", load); // a key given after a 401: load again with it
  await load();
}

async function load() {
  try {
    // The choices come from the service itself, so the page never lists a method or sample it lacks.
    const [samples, spec] = await Promise.all([getJSON("v1/samples"), getJSON("openapi.json")]);
    const props = spec.components.schemas.RenderParams.properties;
    for (const id of ["method", "quality", "sample"]) {
      for (const o of [...$(id).options]) if (o.value) o.remove();
    }
    // An enum, or (nullable, the service choosing when absent) an anyOf of one: both read the same way.
    const choices = (prop) => prop.enum || (prop.anyOf || []).flatMap((a) => a.enum || []);
    fill($("method"), choices(props.method), props.method.default);
    fill($("quality"), choices(props.quality));
    for (const s of samples.samples) state.samples[s.name] = s;
    fill($("sample"), Object.keys(state.samples));
    if (!state.source) chooseSample($("sample").value);
    setStatus("ready", "idle");
    await render(); // the first sample at once: a first look needs no choice
  } catch (e) {
    setStatus(`could not load the service's samples and schema: ${e.message}`, "error");
  }
}

start();
