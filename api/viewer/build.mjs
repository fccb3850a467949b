// Bundles the viewer (three.js and our modules) into one ES module with esbuild.
// Run by `make run` and `make test` through `npm run build:viewer`; the output
// directory (var/viewer by default) is not committed.
import { build } from "esbuild";
import { copyFile, mkdir, rm } from "node:fs/promises";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const out = process.argv[2] ?? "var/viewer";

await rm(out, { recursive: true, force: true });
await mkdir(join(out, "assets"), { recursive: true });
await build({
  entryPoints: [join(here, "src", "main.js")],
  bundle: true,
  format: "esm",
  minify: true,
  sourcemap: true,
  target: ["chrome120", "firefox120"],
  outfile: join(out, "assets", "viewer.js"),
  legalComments: "linked",
  logLevel: "warning",
});
await copyFile(join(here, "index.html"), join(out, "index.html"));
await copyFile(join(here, "style.css"), join(out, "assets", "style.css"));

// the API docs' pages (/docs, /redoc) load these from the server itself, never a CDN
await mkdir(join(out, "docs"), { recursive: true });
for (const [from, name] of [
  ["node_modules/swagger-ui-dist/swagger-ui-bundle.js", "swagger-ui-bundle.js"],
  ["node_modules/swagger-ui-dist/swagger-ui.css", "swagger-ui.css"],
  ["node_modules/swagger-ui-dist/favicon-32x32.png", "favicon.png"],
  ["node_modules/redoc/bundles/redoc.standalone.js", "redoc.standalone.js"],
]) {
  await copyFile(from, join(out, "docs", name));
}
