// Small canvas charts: lines over a shared x, an optional band, and heat maps of counts.

export function lineChart(
  canvas,
  { x, lines, band = null, yLabel = "", xLabel = "", fitY = false, xText = (v) => `${v}` },
) {
  // fitY: the y axis spans the values (which may be negative), else it starts at 0;
  // xText: how the x axis's ends are written
  const g = canvas.getContext("2d");
  const { width: w, height: h } = canvas;
  const left = 52;
  const bottom = 22;
  g.clearRect(0, 0, w, h);
  const ys = lines.flatMap((l) => l.y).concat(band ? [...band.high, ...band.low] : []);
  const low = fitY && ys.length ? Math.min(...ys) : 0;
  const spread = Math.max(1e-9, (ys.length ? Math.max(...ys) : 0) - low);
  const top = low + spread * 1.08;
  const x0 = x.length ? Math.min(...x) : 0;
  const x1 = Math.max(...x, x0 + 1);
  const px = (v) => left + ((v - x0) / (x1 - x0)) * (w - left - 8);
  const py = (v) => h - bottom - ((v - low) / (top - low)) * (h - bottom - 8);
  g.font = "11px system-ui";
  g.fillStyle = "#5c6670";
  g.strokeStyle = "#d5dae0";
  for (const f of [0, 0.5, 1]) {
    const v = low + (top - low) * f;
    g.beginPath();
    g.moveTo(left, py(v));
    g.lineTo(w, py(v));
    g.stroke();
    g.fillText(v.toPrecision(2), 14, py(v) + 4);
  }
  g.fillText(xText(x0), left, h - 6);
  const end = `${xText(x1)} ${xLabel}`.trim();
  g.fillText(end, w - 8 - g.measureText(end).width, h - 6);
  g.save();
  g.translate(10, h / 2 + 30);
  g.rotate(-Math.PI / 2);
  g.fillText(yLabel, 0, 0);
  g.restore();
  if (band) {
    g.fillStyle = "#1c7ed633";
    g.beginPath();
    x.forEach((v, i) => (i ? g.lineTo(px(v), py(band.high[i])) : g.moveTo(px(v), py(band.high[i]))));
    for (let i = x.length - 1; i >= 0; i--) g.lineTo(px(x[i]), py(band.low[i]));
    g.closePath();
    g.fill();
  }
  for (const line of lines) {
    g.strokeStyle = line.colour ?? "#1c7ed6";
    g.fillStyle = line.colour ?? "#1c7ed6";
    g.lineWidth = 1.5;
    g.beginPath();
    x.forEach((v, i) => (i ? g.lineTo(px(v), py(line.y[i])) : g.moveTo(px(v), py(line.y[i]))));
    g.stroke();
    if (x.length < 60) x.forEach((v, i) => g.fillRect(px(v) - 2, py(line.y[i]) - 2, 4, 4));
  }
}

export function heatMap(canvas, grid) {
  // grid: columns of counts (visits of each tile), drawn darker for more
  const g = canvas.getContext("2d");
  const { width: w, height: h } = canvas;
  const cols = grid.length;
  const rows = grid[0]?.length ?? 0;
  const most = Math.max(1, ...grid.flat());
  for (let c = 0; c < cols; c++) {
    for (let r = 0; r < rows; r++) {
      const share = grid[c][r] / most;
      g.fillStyle = `rgba(28, 126, 214, ${0.08 + 0.92 * share})`;
      g.fillRect((c * w) / cols, h - ((r + 1) * h) / rows, w / cols - 1, h / rows - 1);
    }
  }
}

export function footfalls(canvas, run) {
  // legs against time, a bar while each foot is down; the measured cycle (green) and the
  // chapter's (red, dashed) marked from the first lift-off
  const g = canvas.getContext("2d");
  const { width: w, height: h } = canvas;
  const left = 34;
  const bottom = 18;
  const legs = Object.keys(run.stances);
  const row = (h - bottom - 4) / legs.length;
  const px = (t) => left + (t / run.shown_s) * (w - left - 8);
  g.clearRect(0, 0, w, h);
  g.font = "11px system-ui";
  legs.forEach((leg, i) => {
    const y = 4 + (legs.length - 1 - i) * row;
    g.fillStyle = "#5c6670";
    g.fillText(leg.toUpperCase(), 6, y + row * 0.65);
    g.fillStyle = "#1c7ed6";
    for (const [start, length] of run.stances[leg]) g.fillRect(px(start), y + row * 0.15, px(start + length) - px(start), row * 0.7);
  });
  const lifts = legs.flatMap((leg) => run.stances[leg].slice(0, 1).map(([s, l]) => s + l));
  const from = lifts.length ? Math.min(...lifts) : 0;
  const mark = (t, colour, dashed) => {
    if (t > run.shown_s) return;
    g.strokeStyle = colour;
    g.setLineDash(dashed ? [5, 3] : []);
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(px(t), 2);
    g.lineTo(px(t), h - bottom);
    g.stroke();
    g.setLineDash([]);
  };
  mark(from + run.cycle_s, "#2f9e44", false);
  if (run.chapter_cycle_s !== null) mark(from + run.chapter_cycle_s, "#e03131", true);
  g.fillStyle = "#5c6670";
  g.fillText("0", left, h - 5);
  g.fillText(`${run.shown_s.toFixed(1)} s after the warm-up`, w - 150, h - 5);
}
