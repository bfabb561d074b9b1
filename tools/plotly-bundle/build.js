// Builds ../../pressopt/report/static/plotly-pressopt.min.js from entry.js: `npm ci && npm run build`.
// The options are those of plotly.js's own dist bundles (its esbuild-config.js), minified.
const esbuild = require('esbuild');
const path = require('path');
const version = require('plotly.js/package.json').version;

esbuild.build({
    entryPoints: [path.join(__dirname, 'entry.js')],
    outfile: path.join(__dirname, '..', '..', 'pressopt', 'report', 'static', 'plotly-pressopt.min.js'),
    format: 'iife',
    globalName: 'Plotly',
    bundle: true,
    minify: true,
    sourcemap: false,
    alias: { regl: '@plotly/regl' },
    loader: { '.css': 'empty' }, // maplibre's style sheet: no map traces here
    define: { global: 'window', 'define.amd': 'false', 'process.env.NODE_DEBUG': 'false' },
    target: 'es2016',
    legalComments: 'eof',
    banner: { js: `/**
* plotly.js (pressopt bundle: scatter, bar, contour, heatmap, scatter3d, parcoords - minified) v${version}
* Copyright 2012-2026, Plotly, Inc.
* All rights reserved.
* Licensed under the MIT license
*/` },
    logLevel: 'info'
}).catch(() => process.exit(1));
