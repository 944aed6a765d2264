// Validate a .glb with the Khronos glTF validator (npm gltf-validator); prints its JSON report.
// usage: node validate.mjs FILE.glb   (exit code 1 when the report has errors)
import { readFile } from 'node:fs/promises';
import validator from 'gltf-validator';

const file = process.argv[2];
const data = new Uint8Array(await readFile(file));
const report = await validator.validateBytes(data, { maxIssues: 200, writeTimestamp: false });
process.stdout.write(JSON.stringify(report, null, 1) + '\n');
process.exit(report.issues.numErrors > 0 ? 1 : 0);
