// The viewer: four views behind keyboard-reachable tabs; each loads when first shown.
import { adoptToken, say, setToken, token } from "./api.js";
import { Building } from "./building.js";
import { Experiments } from "./experiments.js";
import { Robot } from "./robot.js";
import { Series } from "./series.js";

adoptToken(); // before the tabs read the address's fragment

const tokenForm = document.getElementById("token-form");
const held = () => {
  tokenForm.elements.token.value = "";
  tokenForm.elements.token.placeholder = token() ? "token held for this tab" : "lom_… (for sims, writes)";
  tokenForm.elements.forget.hidden = !token();
};
tokenForm.addEventListener("submit", (event) => {
  event.preventDefault();
  setToken(tokenForm.elements.token.value.trim());
  held();
  say(token() ? "The token will go with every request from this tab." : "");
});
tokenForm.elements.forget.addEventListener("click", () => {
  setToken(null);
  held();
  say("The token is forgotten.");
});
held();

const views = { robot: null, building: null, experiments: null, series: null };
const make = {
  robot: () => new Robot(document.getElementById("robot")),
  building: () => new Building(document.getElementById("building")),
  experiments: () => new Experiments(document.getElementById("experiments")),
  series: () => new Series(document.getElementById("series")),
};
window.lomViewer = views; // tests and the curious read the live state here

function show(name) {
  for (const tab of document.querySelectorAll("nav [role=tab]")) {
    const selected = tab.getAttribute("aria-controls") === name;
    tab.setAttribute("aria-selected", String(selected));
    tab.tabIndex = selected ? 0 : -1;
    document.getElementById(tab.getAttribute("aria-controls")).hidden = !selected;
  }
  if (!views[name]) views[name] = make[name]();
  if (location.hash !== `#${name}`) history.replaceState(null, "", `#${name}`);
}

const tabs = [...document.querySelectorAll("nav [role=tab]")];
for (const [i, tab] of tabs.entries()) {
  tab.addEventListener("click", () => show(tab.getAttribute("aria-controls")));
  tab.addEventListener("keydown", (event) => {
    const to = { ArrowRight: i + 1, ArrowLeft: i - 1, Home: 0, End: tabs.length - 1 }[event.key];
    if (to === undefined) return;
    event.preventDefault();
    const next = tabs[(to + tabs.length) % tabs.length];
    next.focus();
    show(next.getAttribute("aria-controls"));
  });
}
window.addEventListener("unhandledrejection", (event) => {
  // said on the page, and left in the console too: a bug must not pass unseen
  say(`Error: ${event.reason?.message ?? event.reason}`);
});
const fromHash = () => (location.hash.slice(1) in views ? location.hash.slice(1) : "robot");
window.addEventListener("hashchange", () => show(fromHash()));
show(fromHash());
