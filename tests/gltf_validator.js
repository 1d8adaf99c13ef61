// Validate one .gltf/.glb with the Khronos glTF-Validator (npm "gltf-validator", library only).
// Usage: NODE_PATH=<prefix>/node_modules node gltf_validator.js FILE
// Prints {"numErrors", "numWarnings", "numInfos", "messages": [...]} as JSON; external resources
// are read relative to FILE so missing .bin/.ies/.png files are reported.
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

const file = process.argv[2];
const dir = path.dirname(path.resolve(file));
validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
  uri: path.basename(file),
  maxIssues: 0,
  writeTimestamp: false,
  externalResourceFunction: (uri) =>
    fs.promises.readFile(path.resolve(dir, decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
}).then((report) => {
  const issues = report.issues;
  console.log(JSON.stringify({
    numErrors: issues.numErrors, numWarnings: issues.numWarnings, numInfos: issues.numInfos,
    messages: issues.messages,
  }));
}).catch((err) => { console.error(String(err)); process.exit(2); });
