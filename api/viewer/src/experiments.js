// Experiments view: the chapter's gait, bandwidth and learning experiments rerun by the
// server on the stored robot, each measured value beside the chapter's, with their plots.
import { ApiError, api, say } from "./api.js";
import { footfalls, heatMap, lineChart } from "./chart.js";

const COLUMNS = {
  gait: ["profile", "gait", "cycle_s", "duty_factor", "min_stance_legs"],
  bandwidth: ["controller", "gait", "packets_per_s", "utilisation_pct", "peak_pct"],
};

function table(rows, columns, caption) {
  // each measured column, then the chapter's value for it where the chapter has that
  // column: the chapter's values stand apart, once, and a blank says it gives none
  const shown = columns.flatMap((c) => (rows.some((r) => `chapter_${c}` in r) ? [c, `chapter_${c}`] : [c]));
  const t = document.createElement("table");
  t.createCaption().textContent = `${caption}. A blank: the chapter gives no value.`;
  const head = t.createTHead().insertRow();
  for (const c of shown) {
    const chapter = c.startsWith("chapter_");
    const th = Object.assign(document.createElement("th"), {
      scope: "col",
      textContent: chapter ? "chapter" : c.replaceAll("_", " "),
    });
    if (chapter) {
      th.className = "chapter";
      th.title = `The chapter's ${c.slice("chapter_".length).replaceAll("_", " ")}`;
    }
    head.append(th);
  }
  const body = t.createTBody();
  for (const row of rows) {
    const tr = body.insertRow();
    for (const c of shown) {
      const td = tr.insertCell();
      td.textContent = row[c] === null || row[c] === undefined ? "" : String(row[c]);
      if (c.startsWith("chapter_")) td.className = "chapter";
    }
  }
  return t;
}

export class Experiments {
  constructor(root) {
    this.root = root;
    this.form = root.querySelector("#experiment-controls");
    this.out = root.querySelector("#experiment-results");
    this.results = {};
    this.form.addEventListener("submit", (event) => {
      event.preventDefault();
      if (!this.form.reportValidity()) return;
      this.ready = this.run(event.submitter?.value ?? "gait").catch((error) => {
        if (!(error instanceof ApiError)) throw error;
        say(`Refused: ${error.message}`);
      });
    });
    this.ready = this.latest();
  }

  async latest() {
    // what the server computed last (for anyone) is shown at once, nothing run to get it
    const { items } = await api("/experiments");
    for (const found of [...items].reverse()) this.show(found); // the latest ends on top
    if (items.length) say(`Experiments: the last ${items.map((f) => f.name).join(", ")} results`);
  }

  async run(name) {
    const f = this.form;
    const query = new URLSearchParams(
      name === "learning" ? { seeds: f.seeds.value, steps: f.steps.value } : { robot: f.robot.value, seconds: f.seconds.value },
    );
    say(`Running the ${name} experiment…`);
    const found = await api(`/experiments/${name}?${query}`);
    this.results[name] = found;
    this.show(found);
    say(`${name}: done in ${found.took_s} s (cached for the next time)`);
  }

  show(found) {
    const section = document.createElement("section");
    section.className = "experiment";
    section.dataset.experiment = found.name;
    section.append(Object.assign(document.createElement("h2"), { textContent: `${found.name} (${Object.entries(found.parameters).map(([k, v]) => `${k} ${v}`).join(", ")})` }));
    if (found.name === "gait") {
      section.append(table(found.result.runs, COLUMNS.gait, "Cycle time, duty factor and least support per gait, AFSM, each beside the chapter's (Brooks' 2.4 s for Genghis)"));
      const diagrams = document.createElement("div");
      diagrams.className = "footfalls";
      for (const run of found.series.footfalls ?? []) {
        const figure = document.createElement("figure");
        const canvas = Object.assign(document.createElement("canvas"), { width: 460, height: 120 });
        canvas.setAttribute("role", "img");
        const chapter = run.chapter_cycle_s === null ? "the chapter gives none" : `the chapter's ${run.chapter_cycle_s} s dashed red`;
        canvas.setAttribute("aria-label", `Footfalls of ${run.profile}, ${run.gait} gait: each leg's time on the ground; measured cycle ${run.cycle_s} s in green, ${chapter}`);
        footfalls(canvas, run);
        figure.append(canvas, Object.assign(document.createElement("figcaption"), { textContent: `${run.profile}, ${run.gait}: cycle ${run.cycle_s} s (green), chapter ${run.chapter_cycle_s ?? "none"}${run.chapter_cycle_s === null ? "" : " s (red)"}` }));
        diagrams.append(figure);
      }
      section.append(diagrams);
    } else if (found.name === "bandwidth") {
      section.append(table(found.result.runs, COLUMNS.bandwidth, "Channel use per controller and gait, ELMA profile, beside the chapter's Figures 3-15, 3-16 and 4-7"));
      const canvas = Object.assign(document.createElement("canvas"), { width: 720, height: 200 });
      canvas.setAttribute("role", "img");
      canvas.setAttribute("aria-label", "Channel use over time of the chosen run");
      const pick = document.createElement("select");
      pick.setAttribute("aria-label", "Run to plot");
      found.series.bandwidth.forEach((s, i) => pick.add(new Option(`${s.controller}, ${s.gait}`, String(i))));
      const draw = () => {
        const s = found.series.bandwidth[Number(pick.value)];
        lineChart(canvas, { x: s.t, lines: [{ y: s.utilisation_pct }], yLabel: "% of the channel", xLabel: "s" });
      };
      pick.addEventListener("change", draw);
      section.append(pick, canvas);
      draw();
    } else {
      const r = found.result;
      const rows = Object.keys(r.cycle_std_by_step).map((step) => ({
        step,
        spread_s: r.cycle_std_by_step[step],
        chapter_spread_s: r.chapter_cycle_std_by_step[step] ?? null,
      }));
      section.append(table(rows, ["step", "spread_s"], "Spread of the step time over seeds (s), beside the chapter's"));
      section.append(Object.assign(document.createElement("p"), {
        textContent: `Median settling step: ${r.median_settle_step} (chapter: about ${r.chapter_median_settle_step}); unsettled seeds: ${r.unsettled_seeds}.`,
      }));
      const canvas = Object.assign(document.createElement("canvas"), { width: 720, height: 200 });
      canvas.setAttribute("role", "img");
      canvas.setAttribute("aria-label", "Mean step time against step, with its spread");
      const mean = found.series.mean_step_s;
      const spread = found.series.spread_step_s;
      lineChart(canvas, {
        x: mean.map((_, i) => i + 1),
        lines: [{ y: mean }],
        band: { low: mean.map((m, i) => Math.max(0, m - spread[i])), high: mean.map((m, i) => m + spread[i]) },
        yLabel: "step time (s)",
        xLabel: "steps",
      });
      section.append(canvas);
      const maps = document.createElement("div");
      maps.className = "surfaces";
      for (const [step, phases] of Object.entries(found.series.surfaces)) {
        for (const [phase, grid] of Object.entries(phases)) {
          const figure = document.createElement("figure");
          const map = Object.assign(document.createElement("canvas"), { width: 96, height: 96 });
          map.setAttribute("role", "img");
          map.setAttribute("aria-label", `Visits after ${step} steps, ${phase}`);
          heatMap(map, grid);
          figure.append(map, Object.assign(document.createElement("figcaption"), { textContent: `${phase}, step ${step}` }));
          maps.append(figure);
        }
      }
      section.append(maps);
    }
    this.out.querySelector(`[data-experiment="${found.name}"]`)?.remove();
    this.out.prepend(section);
  }
}
