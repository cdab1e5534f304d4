// Headless Debian Chromium through playwright-core (no browser download). WebGL runs on SwiftShader
// (software), the only GL there is on these machines.
import { createRequire } from 'node:module';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { webRoot } from './server.mjs';

const require = createRequire(path.join(webRoot, 'package.json'));
const { chromium } = require('playwright-core');

export const kChromiumArgs = [
  '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync',
  '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
];

/** A fresh browser with its own profile; close() removes the profile. */
export async function launch() {
  const profile = mkdtempSync(path.join(tmpdir(), 'mapfuse-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: kChromiumArgs,
    viewport: { width: 1000, height: 700 },
  });
  return {
    context,
    async close() {
      await context.close();
      rmSync(profile, { recursive: true, force: true });
    },
  };
}
