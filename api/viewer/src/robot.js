// Robot view: the robot assembled from its nodes' localisation models (pose, joints, mesh
// fetched through the node-files API), legs moved by a simulation's event stream, each
// leg's network variables beside it, run controls, lesions and the channel's use.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { API, ApiError, api, authHeaders, say, token } from "./api.js";
import { lineChart } from "./chart.js";
import { TokenEventSource } from "./stream.js";

const SHOWN = [
  ["nviAlphaCmd", "alpha commanded"],
  ["nvoAlphaPos", "alpha"],
  ["nviBetaCmd", "beta commanded"],
  ["nvoBetaPos", "beta"],
  ["nvoGroundContact", "ground contact"],
  ["nvoLegState", "leg state"],
  ["nviGroundOvr", "contact override"],
];
const LESION = { model: { value: 0, state: -1 }, off: { value: 0, state: 0 }, on: { value: 100, state: 1 } };
const CHART_SECONDS = 60;
const REPLAY_SECONDS = 60; // what "Replay" and the download hold: the run's last minute
const DEG = Math.PI / 180;

function turn(group, degrees) {
  group.rotation.set(0, 0, 0);
  group.rotation[group.userData.axis] = degrees * DEG;
}

function place(frame, pose) {
  const [x, y, z] = pose?.translation ?? [0, 0, 0];
  const q = pose?.rotation ?? { w: 1, x: 0, y: 0, z: 0 };
  frame.position.set(x, y, z);
  frame.quaternion.set(q.x, q.y, q.z, q.w);
}

const UNITS = { deg: "°", degC: " °C", "%": " %", s: " s", m: " m", "m/s": " m/s" };

function fieldOf(type, name) {
  // a type's field as the server's SNVT catalogue describes it: by name, or a scalar's one
  return type?.fields?.find((f) => f.name === name) ?? (type?.structured ? null : type?.fields?.[0]);
}

function unitOf(type, field) {
  const unit = fieldOf(type, field)?.unit;
  return unit ? (UNITS[unit] ?? ` ${unit}`) : "";
}

function shown(value, type) {
  if (typeof value === "number") {
    const whole = (fieldOf(type)?.resolution ?? 0.1) >= 1; // a count shows no decimals
    return `${value.toFixed(whole ? 0 : 1)}${unitOf(type)}`;
  }
  if (value && typeof value === "object" && "state" in value) {
    const level = `${value.value}${unitOf(type, "value")}`;
    return value.state === -1 ? "model" : `${value.state ? "on" : "off"} (${level})`;
  }
  return value === undefined || value === null ? "–" : String(value);
}

function label(text) {
  // a name drawn in the 3D view, always facing the camera and never hidden by the meshes
  const canvas = Object.assign(document.createElement("canvas"), { width: 128, height: 64 });
  const g = canvas.getContext("2d");
  g.fillStyle = "rgba(32, 38, 46, 0.85)";
  g.beginPath();
  g.roundRect(4, 8, 120, 48, 12);
  g.fill();
  g.fillStyle = "#fff";
  g.font = "bold 34px system-ui, sans-serif";
  g.textAlign = "center";
  g.textBaseline = "middle";
  g.fillText(text, 64, 33);
  const texture = new THREE.CanvasTexture(canvas);
  texture.colorSpace = THREE.SRGBColorSpace;
  const sprite = new THREE.Sprite(new THREE.SpriteMaterial({ map: texture, depthTest: false }));
  sprite.scale.set(0.08, 0.04, 1);
  sprite.renderOrder = 1;
  sprite.name = `label ${text}`;
  return sprite;
}

export class Robot {
  constructor(root) {
    this.root = root;
    this.form = root.querySelector("#sim-controls");
    this.frames = new Map(); // node id -> three.js group at the node's pose
    this.joints = new Map(); // node id -> { joint name: group }
    this.cards = new Map(); // node id -> { nv name: <dd> }
    this.legNames = new Map(); // node id -> "l1" ...
    this.types = new Map(); // node id -> { nv name: its SNVT, as the catalogue describes it }
    this.run = null;
    this.stream = null;
    this.bandwidth = [];
    this.poses = 0;
    this.replaying = null; // { mixer, scene, clip } while a recording plays
    this.stage();
    this.controls();
    this.ready = this.load(this.form.robot.value);
  }

  // ---------------------------------------------------------------- the 3D stage

  stage() {
    const holder = this.root.querySelector("#robot-stage");
    if (!document.createElement("canvas").getContext("webgl2")) {
      // no 3D here, but the variables, controls and lesions below still work
      holder.textContent = "The 3D view needs WebGL 2, which this browser has turned off.";
      this.world = new THREE.Group();
      return;
    }
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    holder.append(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xdfe4ea);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
    this.camera.position.set(0.9, 0.6, 1.0);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x556070, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 2.0);
    sun.position.set(1, 2, 1.5);
    this.scene.add(sun);
    // the LOM's frames are z-up; three.js draws y-up
    this.world = new THREE.Group();
    this.world.rotation.x = -Math.PI / 2;
    this.scene.add(this.world);
    this.grid = new THREE.GridHelper(2, 20, 0x8893a0, 0xb8c0c8);
    this.scene.add(this.grid);
    this.orbit = new OrbitControls(this.camera, this.renderer.domElement);
    this.orbit.target.set(0, 0, 0);
    new ResizeObserver(() => this.resize(holder)).observe(holder);
    this.resize(holder);
    const canvas = this.renderer.domElement;
    canvas.tabIndex = 0; // arrow keys pan the view once it has the focus
    canvas.setAttribute("role", "img");
    canvas.setAttribute("aria-label", "The robot in 3D: drag or use the arrow keys to move, scroll to zoom");
    this.orbit.listenToKeyEvents(canvas);
    this.clock = new THREE.Clock();
    this.renderer.setAnimationLoop(() => {
      const dt = this.clock.getDelta();
      if (this.root.hidden) return; // no drawing for a hidden tab
      this.replaying?.mixer.update(dt);
      this.orbit.update();
      this.renderer.render(this.scene, this.camera);
    });
  }

  resize(holder) {
    const { clientWidth: w, clientHeight: h } = holder;
    if (!w || !h) return;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  async load(site) {
    const token = (this.loading = (this.loading ?? 0) + 1);
    const current = () => token === this.loading; // a later load wins; this one drops out
    this.wanted = site;
    say(`Loading ${site}…`);
    this.detach();
    const page = await api(`/nodes?site=${encodeURIComponent(site)}&limit=1000`);
    const members = await Promise.all(
      page.items.map(async (node) => [node, await api(`/nodes/${node.id}/lom/localisation`)]),
    );
    if (!current()) return;
    this.clearScene();
    this.site = site;
    for (const [node, loc] of members) {
      const frame = new THREE.Group();
      frame.name = node.id;
      place(frame, loc.pose);
      this.frames.set(node.id, frame);
    }
    const loader = new GLTFLoader().setRequestHeader(authHeaders());
    await Promise.all(
      members.map(async ([node, loc]) => {
        const frame = this.frames.get(node.id);
        (this.frames.get(loc.pose?.parent) ?? this.world).add(frame);
        let tip = frame;
        const joints = {};
        for (const joint of loc.joints ?? []) {
          const group = new THREE.Group();
          group.name = `${node.id}/${joint.name}`;
          group.userData.axis = joint.axis;
          group.userData.variable = joint.variable;
          turn(group, joint.neutral_deg ?? 0);
          tip.add(group);
          tip = group;
          joints[joint.name] = group;
        }
        this.joints.set(node.id, joints);
        const mesh = (loc.representations ?? []).find((r) => r.kind === "mesh");
        if (mesh) {
          // a node's file is named relative to the API's root; any other URL as it is
          const gltf = await loader.loadAsync(new URL(mesh.uri, new URL(`${API}/`, location.href)).href);
          if (!current()) return;
          // each file turns its own z-up frame to y-up; here the world does that once
          gltf.scene.getObjectByName("Z-up")?.quaternion.identity();
          gltf.scene.name = `${node.id}/mesh`;
          const placed = new THREE.Group(); // the mesh's own pose, in the node's frame
          place(placed, mesh.pose);
          placed.add(gltf.scene);
          tip.add(placed);
        }
      }),
    );
    if (!current()) return;
    const legs = page.items.filter((n) => Object.keys(this.joints.get(n.id) ?? {}).length);
    this.catalogue ??= api("/snvt?limit=1000").then((c) => new Map(c.items.map((t) => [t.name, t])));
    const catalogue = await this.catalogue;
    this.cardsFor(legs);
    for (const node of legs) {
      const frame = this.frames.get(node.id);
      const tag = label(this.legNames.get(node.id).toUpperCase());
      tag.position.set(0, 0, 0.06); // above the hip, in the leg's z-up frame
      frame.add(tag);
    }
    await Promise.all(legs.map((n) => this.readVariables(n.id, catalogue)));
    if (!current()) return;
    this.floor();
    say(`${site}: ${page.items.length} nodes, ${legs.length} legs`);
    await this.adopt(site);
  }

  clearScene() {
    this.world.traverse((o) => {
      o.geometry?.dispose();
      for (const m of [o.material].flat()) m?.dispose();
    });
    this.world.clear();
    this.frames.clear();
    this.joints.clear();
  }

  detach() {
    // a run belongs to the robot it was made for: forget it when the robot changes
    this.stream?.close();
    this.stream = null;
    this.run = null;
    this.bandwidth = [];
    const form = this.form;
    this.endReplay();
    for (const name of ["start", "pause", "step", "stop", "replay", "recording"]) form[name].disabled = true;
    form.run.value = "";
  }

  floor() {
    if (!this.renderer) return;
    this.world.updateMatrixWorld(true);
    const box = new THREE.Box3().setFromObject(this.world);
    if (!box.isEmpty()) {
      this.grid.position.y = box.min.y;
      this.orbit.target.copy(box.getCenter(new THREE.Vector3()));
    }
  }

  // ---------------------------------------------------------------- network variables

  cardsFor(legs) {
    const holder = this.root.querySelector("#legs");
    holder.replaceChildren();
    this.cards.clear();
    for (const node of legs) {
      const leg = node.id.split("-").pop();
      this.legNames.set(node.id, leg);
      const card = document.createElement("article");
      card.className = "leg";
      card.dataset.node = node.id;
      const title = document.createElement("h3");
      title.textContent = node.name;
      const lesion = document.createElement("select");
      lesion.name = "lesion";
      lesion.setAttribute("aria-label", `Ground contact of ${node.name}`);
      for (const choice of Object.keys(LESION)) lesion.add(new Option(choice, choice));
      lesion.addEventListener("change", () => this.lesion(node.id, lesion.value));
      title.append(lesion);
      const list = document.createElement("dl");
      const fields = {};
      for (const [name, label] of SHOWN) {
        const term = document.createElement("dt");
        term.textContent = label;
        term.title = name;
        const value = document.createElement("dd");
        value.dataset.nv = name;
        value.textContent = "–";
        list.append(term, value);
        fields[name] = value;
      }
      card.append(title, list);
      holder.append(card);
      this.cards.set(node.id, { fields, lesion });
    }
  }

  async readVariables(nodeId, catalogue) {
    const { items } = await api(`/nodes/${nodeId}/nv`);
    const known = catalogue ?? (await this.catalogue);
    this.types.set(nodeId, Object.fromEntries(items.map((v) => [v.name, known.get(v.type)])));
    const values = Object.fromEntries(items.map((v) => [v.name, v.value]));
    this.showValues(nodeId, values, false);
    for (const group of Object.values(this.joints.get(nodeId) ?? {})) {
      const angle = values[group.userData.variable];
      if (typeof angle === "number") turn(group, angle);
    }
  }

  showValues(nodeId, values, flash = true) {
    const card = this.cards.get(nodeId);
    if (!card) return;
    for (const [name, value] of Object.entries(values)) {
      const cell = card.fields[name];
      if (!cell) continue;
      cell.textContent = shown(value, this.types.get(nodeId)?.[name]);
      if (flash) {
        cell.classList.remove("changed");
        void cell.offsetWidth; // restart the highlight
        cell.classList.add("changed");
      }
      if (name === "nviGroundOvr" && value && typeof value === "object") {
        card.lesion.value = value.state === -1 ? "model" : value.state ? "on" : "off";
      }
    }
  }

  live() {
    const run = this.run;
    return run && run.robot === this.site && run.state !== "stopped" && run.state !== "failed";
  }

  async lesion(nodeId, contact) {
    const card = this.cards.get(nodeId);
    try {
      if (this.live()) {
        await api(`/sims/${this.run.id}/lesions/${this.legNames.get(nodeId)}`, {
          method: "PUT",
          body: { contact },
        });
      } else {
        await api(`/nodes/${nodeId}/nv/nviGroundOvr`, { method: "PUT", body: { value: LESION[contact] } });
      }
      say(`${nodeId}: ground contact ${contact}`);
    } catch (error) {
      if (!(error instanceof ApiError)) throw error;
      say(`${nodeId}: the lesion was refused: ${error.message}`);
      await this.readVariables(nodeId); // show what the server holds, not what was asked
    }
  }

  // ---------------------------------------------------------------- the run

  controls() {
    const form = this.form;
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      this.act(() => this.create())();
    });
    const post = (path, body) => api(`/sims/${this.run.id}/${path}`, { method: "POST", body });
    const act = (action) => async () => {
      try {
        await action();
      } catch (error) {
        if (!(error instanceof ApiError)) throw error;
        say(`Refused: ${error.message}`); // the server's problem detail names the field
      }
    };
    form.start.addEventListener("click", act(async () => this.update(await post("start", { speed: 1 }))));
    form.pause.addEventListener("click", act(async () => this.update(await post("pause"))));
    form.stop.addEventListener("click", act(async () => this.update(await post("stop"))));
    form.replay.addEventListener("click", act(() => (this.replaying ? this.endReplay() : this.replay())));
    form.recording.addEventListener("click", act(() => this.download()));
    form.step.addEventListener(
      "click",
      act(async () => {
        if (!form.ticks.reportValidity()) return;
        this.update(await post("step", { ticks: Number(form.ticks.value) }));
      }),
    );
    this.act = act;
    form.robot.addEventListener("change", () => {
      // a blur after a scripted change fires it again: the robot shown (or coming) stays
      if (form.robot.value !== this.wanted) this.ready = this.load(form.robot.value);
    });
  }

  async adopt(site) {
    // a run already going on this robot (from another tab, the CLI, a restart) is shown at
    // once: its pose, its controls, its stream; "Create run" would only have taken it over
    const runs = await api("/sims");
    const live = runs.items.find((r) => r.robot === site && r.state !== "stopped" && r.state !== "failed");
    if (!live || site !== this.site) return;
    for (const name of ["controller", "gait", "profile"]) this.form[name].value = live[name];
    this.bandwidth = [];
    this.update(live);
    this.listen(live.id);
    say(`${site}: showing run ${live.id.slice(0, 8)}, ${live.state}`);
  }

  async create() {
    const form = this.form;
    const body = {
      robot: form.robot.value,
      controller: form.controller.value,
      gait: form.gait.value,
      profile: form.profile.value,
    };
    if (body.robot !== this.site) await (this.ready = this.load(body.robot));
    // a robot has one run at a time: take over a live one rather than be refused
    const runs = await api("/sims");
    const live = runs.items.find(
      (r) => r.robot === body.robot && r.state !== "stopped" && r.state !== "failed",
    );
    const run = live ?? (await api("/sims", { method: "POST", body }));
    this.bandwidth = [];
    this.update(run);
    this.listen(run.id);
  }

  update(run) {
    this.run = run;
    if (run.robot !== this.site) return; // another robot's run: the buttons stay as they are
    const form = this.form;
    const live = run.state !== "stopped" && run.state !== "failed";
    form.start.disabled = !live || run.state === "running";
    form.pause.disabled = run.state !== "running";
    form.step.disabled = !live || run.state === "running";
    form.stop.disabled = !live;
    form.run.value = `run ${run.id.slice(0, 8)}: ${run.state}, ${run.controller}/${run.gait}/${run.profile}, t = ${run.sim_time_s.toFixed(2)} s`;
    form.recording.disabled = false; // what a run recorded can be replayed or downloaded
    form.replay.disabled = false;
    for (const leg of run.legs ?? []) this.pose(leg);
  }

  listen(runId) {
    this.stream?.close();
    const url = `${API}/sims/${runId}/stream`;
    const stream = token() ? new TokenEventSource(url, authHeaders()) : new EventSource(url);
    this.stream = stream;
    stream.addEventListener("pose", (event) => {
      const { legs, t } = JSON.parse(event.data);
      for (const leg of legs) this.pose(leg);
      this.poses += 1;
      if (this.run) this.run.sim_time_s = t; // where a replay or a download ends
      if (this.run) this.form.run.value = this.form.run.value.replace(/t = [\d.]+ s/, `t = ${t.toFixed(2)} s`);
    });
    stream.addEventListener("nv", (event) => {
      for (const [node, values] of Object.entries(JSON.parse(event.data).values)) {
        this.showValues(node, values);
      }
    });
    stream.addEventListener("bandwidth", (event) => this.chart(JSON.parse(event.data)));
    stream.addEventListener("state", (event) => {
      const state = JSON.parse(event.data);
      if (this.run && state.state) {
        this.update({ ...this.run, ...state, sim_time_s: state.t ?? state.sim_time_s ?? this.run.sim_time_s });
      }
      if (state.error) say(`The run failed: ${state.error}`);
      if (state.state === "stopped" || state.state === "failed") stream.close();
    });
    stream.onerror = () => {
      // EventSource reconnects by itself after a hiccup; only a refusal closes it
      if (stream.readyState === EventSource.CLOSED) say("The simulation's stream closed.");
    };
  }

  // ---------------------------------------------------------------- the recording

  recordingUrl() {
    // the run's poses are in the robot's log from log_offset_s on, in its own clock
    const run = this.run;
    const end = run.log_offset_s + run.sim_time_s;
    const from = Math.max(run.log_offset_s, end - REPLAY_SECONDS);
    return `${API}/robots/${encodeURIComponent(run.robot)}/animation.glb?from=${from.toFixed(3)}&to=${end.toFixed(3)}`;
  }

  async fetchRecording() {
    const response = await fetch(this.recordingUrl(), { headers: authHeaders() });
    if (!response.ok) {
      const problem = await response.json().catch(() => null);
      throw new ApiError(response.status, problem);
    }
    return response.arrayBuffer();
  }

  async download() {
    const data = await this.fetchRecording();
    const link = Object.assign(document.createElement("a"), {
      href: URL.createObjectURL(new Blob([data], { type: "model/gltf-binary" })),
      download: `${this.run.robot}-${this.run.id.slice(0, 8)}.glb`,
    });
    link.click();
    setTimeout(() => URL.revokeObjectURL(link.href), 10_000);
    say(`Downloaded ${link.download}: ${data.byteLength.toLocaleString()} bytes, any glTF viewer replays it`);
  }

  async replay() {
    if (!this.renderer) return;
    const data = await this.fetchRecording();
    const gltf = await new GLTFLoader().parseAsync(data, "");
    const clip = gltf.animations[0];
    if (!clip) throw new ApiError(404, { detail: "the recording holds no animation" });
    const mixer = new THREE.AnimationMixer(gltf.scene);
    const action = mixer.clipAction(clip);
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;
    mixer.addEventListener("finished", () => this.endReplay());
    this.world.visible = false; // the live robot steps aside while the recording plays
    this.scene.add(gltf.scene);
    this.replaying = { mixer, scene: gltf.scene, clip };
    action.play();
    this.form.replay.textContent = "End replay";
    this.form.replay.setAttribute("aria-pressed", "true");
    say(`Replaying ${clip.duration.toFixed(1)} s of run ${this.run.id.slice(0, 8)}`);
  }

  endReplay() {
    const replaying = this.replaying;
    if (!replaying) return;
    this.replaying = null;
    this.scene.remove(replaying.scene);
    replaying.scene.traverse((o) => {
      o.geometry?.dispose();
      for (const m of [o.material].flat()) m?.dispose();
    });
    this.world.visible = true;
    this.form.replay.textContent = "Replay last minute";
    this.form.replay.setAttribute("aria-pressed", "false");
  }

  pose(leg) {
    const joints = this.joints.get(leg.node);
    if (!joints) return;
    if (joints.alpha) turn(joints.alpha, leg.alpha);
    if (joints.beta) turn(joints.beta, leg.beta);
  }

  chart(window_) {
    this.bandwidth.push(window_.utilisation_pct);
    if (this.bandwidth.length > CHART_SECONDS) this.bandwidth.shift();
    document.getElementById("bandwidth-now").textContent = `${window_.utilisation_pct.toFixed(2)} %`;
    const last = window_.t;
    lineChart(document.getElementById("bandwidth-chart"), {
      x: this.bandwidth.map((_, i) => Math.round(last - (this.bandwidth.length - 1 - i))),
      lines: [{ y: this.bandwidth }],
      yLabel: "% of the channel",
      xLabel: "s",
    });
  }

  // ---------------------------------------------------------------- for tests

  drawnPixels() {
    // how many sampled pixels differ from the background: 0 when nothing was drawn
    if (!this.renderer) return 0;
    this.renderer.render(this.scene, this.camera);
    const canvas = this.renderer.domElement;
    const copy = Object.assign(document.createElement("canvas"), { width: 64, height: 64 });
    const g = copy.getContext("2d");
    g.drawImage(canvas, 0, 0, 64, 64);
    const data = g.getImageData(0, 0, 64, 64).data;
    const [r0, g0, b0] = [0xdf, 0xe4, 0xea];
    let drawn = 0;
    for (let i = 0; i < data.length; i += 4) {
      if (Math.abs(data[i] - r0) + Math.abs(data[i + 1] - g0) + Math.abs(data[i + 2] - b0) > 40) drawn++;
    }
    return drawn;
  }

  legTransforms() {
    const out = {};
    for (const [node, joints] of this.joints) {
      const last = Object.values(joints).at(-1);
      if (!last) continue;
      last.updateWorldMatrix(true, false);
      out[node] = last.matrixWorld.toArray();
    }
    return out;
  }

  meshes() {
    const out = [];
    this.world.traverse((o) => {
      if (o.isMesh) out.push(o.name);
    });
    return out;
  }
}
