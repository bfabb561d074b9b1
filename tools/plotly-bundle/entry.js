'use strict';
// The plotly.js of pressopt's report: the core (with scatter) and the trace types the report
// draws. A figure with another trace type needs it registered here, and the bundle rebuilt
// (tests/test_report.py checks the page's trace types against this list).
var Plotly = require('plotly.js/lib/core');

Plotly.register([
    require('plotly.js/lib/bar'),
    require('plotly.js/lib/contour'),
    require('plotly.js/lib/heatmap'),
    require('plotly.js/lib/scatter3d'),
    require('plotly.js/lib/parcoords')
]);

module.exports = Plotly;
