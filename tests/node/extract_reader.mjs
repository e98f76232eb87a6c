// Extracts the Foxglove app's JSON Schema reader, parseJsonSchema of the open-source
// Foxglove Studio (packages/mcap-support/src/parseJsonSchema.ts, MPL-2.0), from the app
// bundle that the published npm package @foxglove/studio-base@1.48.0 ships
// (package/assets/index.js), verbatim, into a CommonJS module beside this file.
//   node extract_reader.mjs BUNDLE OUT
import { readFileSync, writeFileSync } from "node:fs";

const [bundle, out] = process.argv.slice(2);
const text = readFileSync(bundle, "utf8");
const start = text.indexOf("// CONCATENATED MODULE: ../mcap-support/src/parseJsonSchema.ts");
if (start < 0) throw new Error(`${bundle}: no parseJsonSchema module in the bundle`);
const end = text.indexOf("\n// EXTERNAL MODULE", start);
const next = text.indexOf("\n;// CONCATENATED MODULE", start + 10);
const stop = Math.min(...[end, next].filter((i) => i > 0));
const body = text.slice(start, stop);
if (!body.includes("function parseJsonSchema(rootJsonSchema, rootTypeName)")) {
  throw new Error(`${bundle}: the module does not define parseJsonSchema`);
}
writeFileSync(
  out,
  "// Extracted by extract_reader.mjs from @foxglove/studio-base@1.48.0, assets/index.js\n" +
    'const base64 = require("@protobufjs/base64");\n' +
    body +
    "\nmodule.exports = { parseJsonSchema };\n",
);
console.log(`${out}: parseJsonSchema, ${body.length} characters`);
