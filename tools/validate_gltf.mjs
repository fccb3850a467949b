// Validate glTF or GLB files with the Khronos glTF validator; print one JSON report per file.
// Usage: node tools/validate_gltf.mjs FILE...
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

const reports = [];
for (const path of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(path));
  const report = await validator.validateBytes(data, {
    uri: path,
    maxIssues: 100,
    externalResourceFunction: () => Promise.reject(new Error("no external resources")),
  });
  reports.push({ path, ...report.issues, messages: report.issues.messages });
}
process.stdout.write(JSON.stringify(reports));
