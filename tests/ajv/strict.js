// Compiles each JSON Schema file given with Ajv's Draft 2020-12 class in strict mode (every
// strict option on, strictRequired included); prints "ok <file>" or "FAIL <file>: <reason>".
// Exit 1 if any failed.
"use strict";
const fs = require("fs");
const Ajv2020 = require("ajv/dist/2020").default;

let failed = 0;
for (const file of process.argv.slice(2)) {
  const ajv = new Ajv2020({ strict: true, allErrors: true });
  try {
    ajv.compile(JSON.parse(fs.readFileSync(file, "utf8")));
    console.log(`ok ${file}`);
  } catch (error) {
    failed += 1;
    console.log(`FAIL ${file}: ${error.message}`);
  }
}
process.exit(failed === 0 ? 0 : 1);
