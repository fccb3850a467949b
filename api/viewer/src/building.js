// Building view: a site's nodes placed by their locations, floor by floor, adjacency edges
// drawn by kind, static features and tags beside their nodes; pick two nodes for a route.
import { ApiError, api, say } from "./api.js";

const SVG = "http://www.w3.org/2000/svg";
const KIND_COLOURS = {
  corridor: "#495057",
  door: "#1c7ed6",
  opening: "#74c0fc",
  stairs: "#e03131",
  lift: "#2f9e44",
  ramp: "#f08c00",
  escalator: "#c2255c",
  outdoor: "#82c91e",
};
const OTHER = "#868e96";
const MARGIN = 1.5;
const MIN_WIDTH = 16; // plan units a view shows at the least: two nodes do not fill the screen
const MIN_HEIGHT = 10;
const CHAR_WIDTH = 0.33; // of the 0.6-unit label font, roughly
const LABEL_HEIGHT = 0.8;
const STUB = 1.1; // length of a stub to another floor
const STUB_ANGLES = [-45, -135, 45, 135, -90, 90, 0, 180]; // a node's stubs fan out

function el(name, attributes = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attributes)) node.setAttribute(k, v);
  parent?.append(node);
  return node;
}

export class Building {
  constructor(root) {
    this.root = root;
    this.form = root.querySelector("#building-controls");
    this.svg = root.querySelector("#plan");
    this.nodes = new Map(); // id -> node summary
    this.edges = []; // { from, to, kind, two_way }
    this.features = new Map(); // node id -> [feature]
    this.tags = new Map(); // node id -> [tag]
    this.floor = null;
    this.picked = [];
    this.route = null;
    this.legend();
    this.form.addEventListener("submit", (event) => {
      event.preventDefault();
      this.ready = this.load(this.form.site.value);
    });
    this.form.step_free.addEventListener("change", () => this.findRoute());
    this.ready = this.load(this.form.site.value);
  }

  legend() {
    const list = this.root.querySelector("#legend");
    for (const [kind, colour] of Object.entries(KIND_COLOURS)) {
      const item = document.createElement("li");
      const swatch = document.createElement("span");
      swatch.style.background = colour;
      item.append(swatch, kind);
      list.append(item);
    }
    const extra = [
      ["#2b8a3e", "static feature"],
      ["#ae3ec9", "tagged person or thing"],
      ["#e8590c", "route"],
    ];
    for (const [colour, label] of extra) {
      const item = document.createElement("li");
      const swatch = document.createElement("span");
      swatch.style.background = colour;
      item.append(swatch, label);
      list.append(item);
    }
  }

  async load(site) {
    say(`Loading ${site}…`);
    this.picked = [];
    this.clearRoute();
    const page = await api(`/nodes?site=${encodeURIComponent(site)}&limit=1000`);
    this.nodes = new Map(page.items.map((n) => [n.id, n]));
    const adjacency = await Promise.all(
      page.items.map(async (n) => [n.id, await api(`/nodes/${n.id}/lom/adjacency`)]),
    );
    this.edges = adjacency.flatMap(([from, model]) =>
      model.edges.map((e) => ({ from, to: e.to, kind: e.kind, two_way: e.direction === "both" })),
    );
    const [features, tags] = await Promise.all([
      api("/features/static?limit=1000"),
      api("/features/dynamic?limit=1000"),
    ]);
    this.features = group(features.items.filter((f) => this.nodes.has(f.node)));
    this.tags = group(tags.items.filter((t) => this.nodes.has(t.node)));
    const floors = [...new Set(page.items.map((n) => n.location.floor ?? ""))].sort();
    this.extent = fit([...this.nodes.values()]); // one scale for every floor of the site
    this.floorButtons(floors);
    this.show(floors[0] ?? "");
    say(`${site}: ${this.nodes.size} nodes, ${this.edges.length} edges`);
  }

  floorButtons(floors) {
    const holder = this.root.querySelector("#floors");
    holder.replaceChildren();
    for (const floor of floors) {
      const button = document.createElement("button");
      button.type = "button";
      button.textContent = floor ? `Floor ${floor}` : "No floor";
      button.dataset.floor = floor;
      button.addEventListener("click", () => this.show(floor));
      holder.append(button);
    }
  }

  show(floor) {
    this.floor = floor;
    for (const b of this.root.querySelectorAll("#floors button")) {
      b.setAttribute("aria-pressed", String(b.dataset.floor === floor));
    }
    const here = [...this.nodes.values()].filter((n) => (n.location.floor ?? "") === floor);
    const { x0, y0, width, height } = this.extent;
    this.svg.setAttribute("viewBox", `${x0} ${y0} ${width} ${height}`); // north up
    this.svg.setAttribute("preserveAspectRatio", "xMidYMid meet");
    this.svg.replaceChildren();
    const at = (n) => [n.location.x ?? 0, -(n.location.y ?? 0)];
    // labels go where they cover no node and no label already placed, and stay in view
    const taken = here.map((n) => {
      const [x, y] = at(n);
      return box(x - 0.5, y - 0.5, x + 0.5, y + 0.5);
    });
    const place = (text, candidates) => {
      const width = CHAR_WIDTH * text.length;
      const boxes = candidates.map((c) => ({ ...c, box: labelBox(c, width) }));
      const free = boxes.find((c) => inside(c.box, this.extent) && !taken.some((t) => overlaps(t, c.box)));
      const chosen = free ?? boxes.find((c) => inside(c.box, this.extent)) ?? boxes[0];
      taken.push(chosen.box);
      const { box: _, ...attributes } = chosen;
      return attributes;
    };
    const edges = el("g", { class: "edges" }, this.svg);
    const stubs = new Map(); // node id -> stubs drawn from it so far
    const stubLabels = [];
    for (const e of this.edges) {
      const a = this.nodes.get(e.from);
      const b = this.nodes.get(e.to);
      if (!a || !b) continue;
      const fa = a.location.floor ?? "";
      const fb = b.location.floor ?? "";
      if (fa !== floor && fb !== floor) continue;
      const colour = KIND_COLOURS[e.kind] ?? OTHER;
      const title = `${e.kind}: ${a.name} → ${b.name}${e.two_way ? " (both ways)" : ""}`;
      if (fa !== fb) {
        // to another floor: a stub at this floor's end, saying where it leads
        const [mine, there] = fa === floor ? [a, b] : [b, a];
        const k = stubs.get(mine.id) ?? 0;
        stubs.set(mine.id, k + 1);
        const turn = (STUB_ANGLES[k % STUB_ANGLES.length] * Math.PI) / 180;
        const [x, y] = at(mine);
        const [dx, dy] = [Math.cos(turn), Math.sin(turn)];
        const stub = el("line", { class: `edge stub kind-${e.kind}`, x1: x, y1: y, x2: x + STUB * dx, y2: y + STUB * dy, stroke: colour }, edges);
        el("title", {}, stub).textContent = title;
        stubLabels.push({ x: x + (STUB + 0.15) * dx, y: y + (STUB + 0.15) * dy, dx, colour, text: `${e.kind} to floor ${there.location.floor ?? "?"}` });
        continue;
      }
      const [ax, ay] = at(a);
      const [bx, by] = at(b);
      const line = el("line", {
        class: `edge kind-${e.kind}`,
        x1: ax, y1: ay, x2: bx, y2: by,
        stroke: colour,
        "stroke-dasharray": e.two_way ? "" : "0.6 0.3",
      }, edges); // prettier-ignore
      el("title", {}, line).textContent = title;
    }
    this.routeLayer = el("g", { class: "route-layer" }, this.svg);
    const layer = el("g", { class: "nodes" }, this.svg);
    for (const n of here) {
      const [x, y] = at(n);
      const g = el("g", { class: "node", tabindex: "0", role: "button", "data-node": n.id, "aria-label": n.name }, layer);
      el("circle", { class: "spot", cx: x, cy: y, r: 0.45 }, g);
      el("text", place(n.name, nodeLabelSpots(x, y)), g).textContent = n.name;
      el("title", {}, g).textContent = `${n.name} (${n.id})`;
      (this.features.get(n.id) ?? []).forEach((f, i) => {
        const square = el("rect", { class: "feature", x: x - 0.9 - i * 0.6, y: y + 0.5, width: 0.45, height: 0.45 }, g);
        el("title", {}, square).textContent = `${f.kind}: ${f.label}`;
      });
      (this.tags.get(n.id) ?? []).forEach((t, i) => {
        const dot = el("circle", { class: "tag", cx: x + 0.8 + i * 0.6, cy: y + 0.75, r: 0.22 }, g);
        el("title", {}, dot).textContent = `${t.kind} ${t.tag}${t.label ? `: ${t.label}` : ""}`;
      });
      g.setAttribute("aria-pressed", String(this.picked.includes(n.id)));
      if (this.picked.includes(n.id)) g.classList.add("picked");
      g.addEventListener("click", () => this.pick(n.id));
      g.addEventListener("keydown", (event) => {
        if (event.key === "Enter" || event.key === " ") {
          event.preventDefault();
          this.pick(n.id);
        }
      });
    }
    const labels = el("g", { class: "stub-labels" }, this.svg);
    for (const stub of stubLabels) {
      const anchor = stub.dx < -0.1 ? "end" : stub.dx > 0.1 ? "start" : "middle";
      const spots = [{ x: stub.x, y: stub.y + 0.2, "text-anchor": anchor }, { x: stub.x, y: stub.y + 0.9, "text-anchor": anchor }, { x: stub.x, y: stub.y - 0.5, "text-anchor": anchor }];
      el("text", { class: "stub-label", fill: stub.colour, ...place(stub.text, spots) }, labels).textContent = stub.text;
    }
    this.drawRoute();
  }

  clearRoute() {
    this.route = null;
    this.asked = (this.asked ?? 0) + 1; // a route still on its way is no longer wanted
    this.root.querySelector("#route-summary").textContent = "No route yet.";
    this.root.querySelector("#route-steps").replaceChildren();
    this.drawRoute();
  }

  pick(nodeId) {
    this.picked = this.picked.length >= 2 ? [nodeId] : [...this.picked, nodeId];
    if (this.picked.length === 1) this.clearRoute();
    const names = this.picked.map((id) => this.nodes.get(id)?.name ?? id);
    this.form.picked.value = this.picked.length === 1 ? `From ${names[0]}: pick a destination.` : `${names[0]} → ${names[1]}`;
    for (const g of this.svg.querySelectorAll(".node")) {
      const picked = this.picked.includes(g.dataset.node);
      g.classList.toggle("picked", picked);
      g.setAttribute("aria-pressed", String(picked));
    }
    if (this.picked.length === 2) this.findRoute();
  }

  async findRoute() {
    if (this.picked.length !== 2) return;
    const [from, to] = this.picked;
    const query = new URLSearchParams({ from, to });
    if (this.form.step_free.checked) query.set("step_free", "true");
    const summary = this.root.querySelector("#route-summary");
    const steps = this.root.querySelector("#route-steps");
    const asked = (this.asked = (this.asked ?? 0) + 1);
    try {
      const route = await api(`/routes?${query}`);
      if (asked !== this.asked) return; // a later question is being answered
      this.route = route;
      summary.textContent = `Difficulty ${this.route.cost}, ${this.route.hops} hops${this.form.step_free.checked ? ", step-free" : ""}.`;
      steps.replaceChildren(...this.route.steps.map((s) => Object.assign(document.createElement("li"), { textContent: s })));
    } catch (error) {
      if (!(error instanceof ApiError)) throw error;
      if (asked !== this.asked) return;
      this.route = null;
      summary.textContent = error.message; // the server names the constraint that cut it off
      steps.replaceChildren();
    }
    this.drawRoute();
  }

  drawRoute() {
    if (!this.routeLayer) return;
    this.routeLayer.replaceChildren();
    if (!this.route) return;
    const points = this.route.nodes
      .map((id) => this.nodes.get(id))
      .filter((n) => n && (n.location.floor ?? "") === this.floor)
      .map((n) => `${n.location.x ?? 0},${-(n.location.y ?? 0)}`);
    if (points.length) el("polyline", { class: "route", points: points.join(" ") }, this.routeLayer);
  }
}

function nodeLabelSpots(x, y) {
  // right of the node, left, below, above, then further out
  return [
    { x: x + 0.6, y: y + 0.2 },
    { x: x - 0.6, y: y + 0.2, "text-anchor": "end" },
    { x, y: y + 1.3, "text-anchor": "middle" },
    { x, y: y - 0.8, "text-anchor": "middle" },
    { x: x + 0.6, y: y + 1.1 },
    { x: x - 0.6, y: y - 0.7, "text-anchor": "end" },
  ];
}

function labelBox(spot, width) {
  // a label's extent from its anchor point (the text's baseline)
  const anchor = spot["text-anchor"] ?? "start";
  const x0 = anchor === "end" ? spot.x - width : anchor === "middle" ? spot.x - width / 2 : spot.x;
  return box(x0, spot.y - LABEL_HEIGHT * 0.75, x0 + width, spot.y + LABEL_HEIGHT * 0.25);
}

function box(x0, y0, x1, y1) {
  return { x0, y0, x1, y1 };
}

function overlaps(a, b) {
  return a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1;
}

function inside(b, extent) {
  return b.x0 >= extent.x0 && b.y0 >= extent.y0 && b.x1 <= extent.x0 + extent.width && b.y1 <= extent.y0 + extent.height;
}

function fit(nodes) {
  // the plan's extent in SVG units (y down): every node of the site with room for its
  // label either side, at least MIN_WIDTH by MIN_HEIGHT, centred on the nodes
  const xs = nodes.length ? nodes.map((n) => n.location.x ?? 0) : [0];
  const ys = nodes.length ? nodes.map((n) => -(n.location.y ?? 0)) : [0];
  const longest = Math.max(0, ...nodes.map((n) => n.name.length)) * CHAR_WIDTH;
  let [x0, x1] = [Math.min(...xs) - longest - MARGIN, Math.max(...xs) + longest + MARGIN];
  let [y0, y1] = [Math.min(...ys) - STUB - 2 * MARGIN, Math.max(...ys) + STUB + 2 * MARGIN];
  if (x1 - x0 < MIN_WIDTH) [x0, x1] = [(x0 + x1 - MIN_WIDTH) / 2, (x0 + x1 + MIN_WIDTH) / 2];
  if (y1 - y0 < MIN_HEIGHT) [y0, y1] = [(y0 + y1 - MIN_HEIGHT) / 2, (y0 + y1 + MIN_HEIGHT) / 2];
  return { x0, y0, width: x1 - x0, height: y1 - y0 };
}

function group(items) {
  const out = new Map();
  for (const item of items) out.set(item.node, [...(out.get(item.node) ?? []), item]);
  return out;
}
