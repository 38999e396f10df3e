#!/usr/bin/env python3
"""Prints the zoo's table (markdown) from data/zoo/*/zoo_info.json."""

import glob
import json
import os
import sys

root = sys.argv[1] if len(sys.argv) > 1 else "data/zoo"
print("| scene | resolution | spp | render min, wall | render min, CPU (all threads) | noise floor dB: image (object px) | coverage (min-max) | stresses |")
print("|---|---|---|---|---|---|---|---|")
for path in sorted(glob.glob(os.path.join(root, "*", "zoo_info.json"))):
    with open(path) as f:
        z = json.load(f)
    lo, hi = z["coverage_range_train"]
    c = z.get("render_cpu_seconds")
    cpu = "n/a" if c is None else f"{c / 60:.1f}"
    print(f"| {z['name']} | {z['width']}x{z['height']} | {z['spp']} | "
          f"{z['render_seconds'] / 60:.1f} | {cpu} | {z['noise']['noise_floor_db']:.1f} "
          f"({z['noise'].get('noise_floor_object_db', float('nan')):.1f}) | "
          f"{100 * z['coverage_mean_alpha_train']:.1f} % ({100 * lo:.0f}-{100 * hi:.0f} %) | "
          f"{z['description']} |")
