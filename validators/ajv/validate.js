// Usage: node validate.js --schemas DIR [--strict-profile] FILE...
// Validates Myosolid documents with ajv (JSON Schema 2020-12) in strict mode against DIR's schemas.
// Prints one JSON object mapping each FILE to {"parsed", "valid", "errors": [{instancePath, keyword, message}]}.
// Exit status 0 whenever it ran (the verdicts are data), 2 on a usage error or a schema that does not compile.
"use strict";
const fs = require("fs");
const path = require("path");
const Ajv2020 = require("ajv/dist/2020");

const SCHEMAS = ["document.schema.json", "strict.schema.json", "report.schema.json", "catalogue.schema.json"];
const USAGE = `usage: node validate.js --schemas DIR [--strict-profile] FILE...

Compiles DIR's ${SCHEMAS.join(", ")} with ajv in strict mode, then validates
each FILE against document.schema.json (and, with --strict-profile, strict.schema.json too).
Prints one JSON object: {FILE: {"parsed": bool, "valid": bool, "errors": [{instancePath, keyword, message}]}}.
A FILE that cannot be read or parsed gets {"parsed": false, "valid": false, "errors": [], "error": MESSAGE}.
Exit status: 0 when it ran, 2 on a usage error or a schema that does not compile.`;

function parseArgs(argv) {
  const args = { schemas: null, strictProfile: false, files: [], help: false };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    if (a === "--help" || a === "-h") args.help = true;
    else if (a === "--strict-profile") args.strictProfile = true;
    else if (a === "--schemas") {
      if (i + 1 >= argv.length) throw new Error("--schemas needs a directory");
      args.schemas = argv[++i];
    } else if (a.startsWith("--schemas=")) args.schemas = a.slice("--schemas=".length);
    else if (a === "--") args.files.push(...argv.slice(i + 1)), (i = argv.length);
    else if (a.startsWith("-") && a !== "-") throw new Error(`unknown option ${a}`);
    else args.files.push(a);
  }
  return args;
}

// Registers every schema by its $id, then compiles each one; returns {file: validateFunction} or throws.
function compileSchemas(dir) {
  const ajv = new Ajv2020({ strict: true, allErrors: true });
  const ids = {};
  for (const name of SCHEMAS) {
    const file = path.join(dir, name);
    let schema;
    try {
      schema = JSON.parse(fs.readFileSync(file, "utf8"));
    } catch (err) {
      throw new Error(`${file}: ${err.message}`);
    }
    if (typeof schema.$id !== "string") throw new Error(`${file}: no $id`);
    try {
      ajv.addSchema(schema);
    } catch (err) {
      throw new Error(`${file}: ${err.message}`);
    }
    ids[name] = schema.$id;
  }
  const compiled = {};
  const failures = [];
  for (const name of SCHEMAS) {
    try {
      compiled[name] = ajv.getSchema(ids[name]);
    } catch (err) {
      failures.push(`${path.join(dir, name)}: ${err.message}`);
    }
  }
  if (failures.length) throw new Error(failures.join("\n"));
  return compiled;
}

function verdict(file, validators) {
  let doc;
  try {
    doc = JSON.parse(fs.readFileSync(file, "utf8"));
  } catch (err) {
    return { parsed: false, valid: false, errors: [], error: err.message };
  }
  const errors = [];
  for (const validate of validators) {
    if (!validate(doc)) {
      for (const e of validate.errors) errors.push({ instancePath: e.instancePath, keyword: e.keyword, message: e.message });
    }
  }
  return { parsed: true, valid: errors.length === 0, errors };
}

function main(argv) {
  let args;
  try {
    args = parseArgs(argv);
  } catch (err) {
    console.error(`${err.message}\n${USAGE}`);
    return 2;
  }
  if (args.help) {
    console.log(USAGE);
    return 0;
  }
  if (!args.schemas || args.files.length === 0) {
    console.error(USAGE);
    return 2;
  }
  let compiled;
  try {
    compiled = compileSchemas(args.schemas);
  } catch (err) {
    console.error(`schema compile error (ajv strict mode):\n${err.message}`);
    return 2;
  }
  const validators = [compiled["document.schema.json"]];
  if (args.strictProfile) validators.push(compiled["strict.schema.json"]);
  const out = {};
  for (const file of args.files) out[file] = verdict(file, validators);
  process.stdout.write(JSON.stringify(out, null, 2) + "\n");
  return 0;
}

process.exitCode = main(process.argv.slice(2));
