// Series view: any node's variable over a chosen time range, in aligned buckets (mean, with
// the least and greatest as a band), asked again every few seconds while "live" is ticked.
import { ApiError, api, say } from "./api.js";
import { lineChart } from "./chart.js";

const RANGES = { "5m": 300, "1h": 3600, "1d": 86400, "7d": 604800 };
const BUCKETS = 120; // the chart's resolution: each range in about this many buckets
const WIDTHS = [1, 5, 10, 30, 60, 300, 600, 1800, 3600, 21600, 86400];
const LIVE_S = 2;

export function bucketWidth(rangeS) {
  // the narrowest of the server's friendly widths that keeps the buckets within BUCKETS
  return WIDTHS.find((w) => rangeS / w <= BUCKETS) ?? WIDTHS[WIDTHS.length - 1];
}

export class Series {
  constructor(root) {
    this.root = root;
    this.form = root.querySelector("#series-controls");
    this.canvas = root.querySelector("#series-chart");
    this.summary = root.querySelector("#series-summary");
    this.timer = null;
    this.shown = null; // the last answer drawn: tests and the curious read it here
    this.form.addEventListener("submit", (event) => {
      event.preventDefault();
      this.load();
    });
    this.form.elements.live.addEventListener("change", () => this.schedule());
  }

  schedule() {
    clearTimeout(this.timer);
    if (this.form.elements.live.checked && !this.root.hidden) {
      this.timer = setTimeout(() => this.load(), LIVE_S * 1000);
    }
  }

  async load() {
    const f = this.form.elements;
    const rangeS = RANGES[f.range.value];
    const every = bucketWidth(rangeS);
    // aligned to the width, so the server answers from its rollups where one fits
    const end = Math.ceil(Date.now() / 1000 / every) * every;
    const query = new URLSearchParams({
      from: new Date((end - rangeS) * 1000).toISOString(),
      to: new Date(end * 1000).toISOString(),
      every: `${every}s`,
      agg: "mean,min,max,count",
    });
    const path = `/nodes/${encodeURIComponent(f.node.value)}/nv/${encodeURIComponent(f.nv.value)}/series`;
    try {
      const answer = await api(`${path}?${query}`);
      this.draw(answer, every);
    } catch (error) {
      if (!(error instanceof ApiError)) throw error;
      this.summary.textContent = error.message;
      say(error.message);
    }
    this.schedule();
  }

  draw(answer, every) {
    const filled = answer.buckets.filter((b) => b.count > 0);
    const x = filled.map((b) => Date.parse(b.t) / 1000);
    const long = Date.parse(answer.to) - Date.parse(answer.from) > 86400e3;
    lineChart(this.canvas, {
      x,
      lines: [{ y: filled.map((b) => b.mean) }],
      band: { low: filled.map((b) => b.min), high: filled.map((b) => b.max) },
      yLabel: answer.nv,
      xLabel: "UTC",
      fitY: true,
      // the bucket's start, as a clock (and a date, over more than a day)
      xText: (t) => new Date(t * 1000).toISOString().slice(long ? 5 : 11, 19).replace("T", " "),
    });
    const count = filled.reduce((sum, b) => sum + b.count, 0);
    const last = filled.at(-1);
    this.summary.textContent = count
      ? `${count} values in ${filled.length} buckets of ${every} s; the last bucket's mean ${last.mean.toPrecision(4)}`
      : "No values in this range.";
    this.canvas.setAttribute("aria-label", `${answer.node} ${answer.nv}: ${this.summary.textContent}`);
    this.shown = { ...answer, count };
  }
}
