// The Foxglove app's JSON Schema reader over channel schemas, and message paths resolved
// in the datatypes it produced, as the app's plot panels resolve them.
//   stdin:  {"channels": [{"topic", "schemaName", "schema"}], "paths": ["topic.field[0].@degrees"]}
//   stdout: {"channels": {topic: {"ok", "error", "types"}}, "paths": {path: "ok" | error}}
import { createRequire } from "node:module";
import { readFileSync } from "node:fs";

const require = createRequire(import.meta.url);
const { parseJsonSchema } = require("./vendor/parseJsonSchema.cjs");
const input = JSON.parse(readFileSync(0, "utf8"));
const parsed = {};
const result = { channels: {}, paths: {} };
for (const ch of input.channels) {
  try {
    const { datatypes } = parseJsonSchema(JSON.parse(ch.schema), ch.schemaName);
    parsed[ch.topic] = { root: ch.schemaName, datatypes };
    result.channels[ch.topic] = { ok: true, types: [...datatypes.keys()] };
  } catch (error) {
    result.channels[ch.topic] = { ok: false, error: String(error.message ?? error) };
  }
}

function resolve(path) {
  const topic = Object.keys(parsed)
    .filter((t) => path.startsWith(`${t}.`))
    .sort((a, b) => b.length - a.length)[0];
  if (topic === undefined) return `no parsed channel for ${path}`;
  const { root, datatypes } = parsed[topic];
  let type = root;
  let field;
  for (const part of path.slice(topic.length + 1).split(".")) {
    if (part.startsWith("@")) continue; // a modifier (@degrees), not a field
    const m = /^([A-Za-z_][A-Za-z0-9_]*)((\[\d+\])*)$/.exec(part);
    if (m === null) return `cannot read ${part}`;
    const def = datatypes.get(type);
    if (def === undefined) return `${m[1]}: ${type} is not a message type`;
    field = def.definitions.find((f) => f.name === m[1] && f.isConstant !== true);
    if (field === undefined) return `${type} has no field ${m[1]}`;
    if (m[2] && field.isArray !== true) return `${m[1]} is not an array`;
    type = field.type;
  }
  if (field?.isComplex === true) return `${path} ends on a message, not a value`;
  return "ok";
}
for (const path of input.paths) result.paths[path] = resolve(path);
console.log(JSON.stringify(result));
