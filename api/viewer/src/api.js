// The server's REST API, same origin, as JSON; problem+json errors become Errors with the detail.
export const API = "/api/v1";
const TOKEN_KEY = "lom-token";
const RETRIES = 3;

export class ApiError extends Error {
  constructor(status, problem) {
    super(problem?.detail || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }
}

// A token handed over in the address's fragment (viewer/#token=lom_…, as `make run` prints
// it) is kept for this tab only and taken out of the address, so it is neither bookmarked
// nor sent to the server in a URL. Reads need none unless the server says so; sims do.
export function adoptToken(hash = location.hash) {
  const parts = hash.replace(/^#/, "").split("&");
  const given = parts.find((part) => part.startsWith("token="));
  if (!given) return;
  setToken(decodeURIComponent(given.slice("token=".length)));
  const rest = parts.filter((part) => part !== given).join("&");
  history.replaceState(null, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function authHeaders() {
  const held = token();
  return held ? { Authorization: `Bearer ${held}` } : {};
}

const pause = (seconds) => new Promise((resolve) => setTimeout(resolve, seconds * 1000));

export async function api(path, { method = "GET", body, signal } = {}) {
  const headers = { ...authHeaders(), ...(body === undefined ? {} : { "Content-Type": "application/json" }) };
  for (let attempt = 0; ; attempt += 1) {
    const response = await fetch(API + path, {
      method,
      signal,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    // over the token's rate (a building of many nodes asks for each): wait as told, then again
    if (response.status === 429 && attempt < RETRIES) {
      await pause(Number(response.headers.get("Retry-After")) || 1);
      continue;
    }
    const text = await response.text();
    const data = text ? JSON.parse(text) : null;
    if (!response.ok) throw new ApiError(response.status, data);
    return data;
  }
}

export function say(message) {
  document.getElementById("status").textContent = message;
}
