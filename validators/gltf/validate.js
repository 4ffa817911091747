// Usage: node validate.js FILE.glb [...]: prints the Khronos glTF-Validator report of each file as one JSON line.
// Exit status 0 when every file has no errors and no warnings, 1 otherwise, 2 on a usage or read error.
"use strict";
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

async function main(files) {
  if (files.length === 0) {
    console.error("usage: node validate.js FILE.glb [...]");
    return 2;
  }
  let clean = true;
  for (const file of files) {
    const data = new Uint8Array(fs.readFileSync(file));
    const report = await validator.validateBytes(data, {
      uri: path.basename(file),
      maxIssues: 100,
      externalResourceFunction: () => Promise.reject(new Error("external resources are not read")),
    });
    const issues = report.issues;
    console.log(JSON.stringify({ file, errors: issues.numErrors, warnings: issues.numWarnings,
                                 infos: issues.numInfos, hints: issues.numHints, messages: issues.messages }));
    if (issues.numErrors > 0 || issues.numWarnings > 0) clean = false;
  }
  return clean ? 0 : 1;
}

main(process.argv.slice(2)).then((code) => process.exit(code), (err) => {
  console.error(String(err));
  process.exit(2);
});
