#!/usr/bin/env python3
"""Every result table of the README and docs/, generated from committed score files.

Two commands:

    python3 pipelines/tables.py collect --scene checkers --preset cpu --seeds 0,1,2
        Reads a study's runs (work/<scene>/<method>/<preset>-seed<k>/: scores.json,
        train_summary.json, render/test/render_summary.json, and compare's
        background_scores.json) and writes pipelines/results/<scene>/<preset>.json: every
        seed's per-scale scores, small enough to commit, stamped with the commit the
        binaries were built from.

    python3 pipelines/tables.py write [--check]      (make tables / the test suite)
        Rewrites every generated block of README.md and docs/**/*.md from those files.
        --check writes nothing and exits 1 naming each block that differs from what
        would be written (a table edited by hand, or a score file changed since).

A generated block in a Markdown file:

    <!-- table: KIND key=value ... -->
    (generated; do not edit)
    <!-- /table -->

KIND is one of
    methods  scene= preset= [metric=psnr|ssim|lpips] [methods=a,b]
             mean ± std over seeds per scale and the mean over scales (Avg), with the
             background-only row (what a collapsed run scores) for psnr and ssim
    paired   scene= preset= [baseline=nerf] [methods=a,b]
             per scale, method − baseline seed by seed, mean ± std, and in how many seeds
             the sign holds (bold: in every seed; otherwise within the seed spread)
    spurious scene= preset= [methods=a,b]
             per scale, % of ground-truth background pixels rendered off by more than the
             threshold that `score` states (the study's grey pixels), mean ± std
    cross    preset= scenes=a,b [method=scale_pe | methods=a,b] [baseline=nerf]
             one row per scene (and method): method − baseline per scale as in `paired`;
             with several methods, a scene's rows are the methods its file has
    cost     scene= preset= [methods=a,b]
             training and test-render seconds (mean over seeds) and parameters
    speed    (no keys) `make bench`'s training step and render per network and method,
             against the peer's step of the same network (pipelines/results/speed.json,
             written by `collect-speed`)
Only the Python standard library is used.
"""
import argparse
import datetime
import glob
import json
import math
import os
import platform
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FORMAT = 1
BLOCK = re.compile(r"(<!-- table: (?P<spec>[^>]*?) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


class Error(Exception):
    pass


# ---------------------------------------------------------------------------- collect


def read_json(path, what):
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise Error(f"{path}: not found ({what})")
    except json.JSONDecodeError as e:
        raise Error(f"{path}: not valid JSON ({e})")


def write_atomic(path, text):
    """Writes `text` to `path` through a temporary file renamed into place."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def git_commit(repo):
    """The short commit of `repo` and whether its tracked sources differ from it."""
    try:
        commit = subprocess.run(["git", "-C", repo, "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", repo, "status", "--porcelain", "--untracked-files=no",
                                "--", "src", "bin", "Cargo.toml", "Cargo.lock", "pipelines"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None, False
    return commit, bool(dirty)


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def collect_run(run_dir, split):
    scores = read_json(os.path.join(run_dir, "scores.json"), "run `make score` first")
    summary = read_json(os.path.join(run_dir, "train_summary.json"), "the run did not finish")
    render = os.path.join(run_dir, "render", split, "render_summary.json")
    render_s = None
    if os.path.exists(render):
        render_s = read_json(render, "").get("seconds")
    levels = scores["levels"]
    return {
        "seed": summary.get("seed"),
        "psnr": [lv["psnr"] for lv in levels],
        "ssim": [lv.get("ssim") for lv in levels],
        "lpips": [lv.get("lpips") for lv in levels],
        "background_off": [lv.get("background_off_fraction") for lv in levels],
        "avg": {k: scores["avg"].get(k) for k in ("psnr", "ssim", "lpips")},
        "train_seconds": summary.get("elapsed_seconds"),
        "render_seconds": render_s,
        "iterations": summary.get("iterations"),
        "params": summary.get("num_params"),
        "collapsed": summary.get("collapsed", False),
        "skipped_steps": summary.get("skipped_steps"),
    }, [lv["label"] for lv in levels], scores.get("background_threshold")


def collect(a):
    seeds = [int(s) for s in a.seeds.split(",")]
    methods = a.methods.split(",")
    scene_dir = os.path.join(a.workdir, a.scene)
    runs, labels, threshold = {}, None, None
    for m in methods:
        runs[m] = []
        for k in seeds:
            d = os.path.join(scene_dir, m, f"{a.preset}-seed{k}")
            row, lab, thr = collect_run(d, a.split)
            if row["seed"] != k:
                raise Error(f"{d}/train_summary.json: seed {row['seed']}, expected {k}")
            if labels is not None and lab != labels:
                raise Error(f"{d}/scores.json: scales {lab}, expected {labels} as the other runs")
            labels, threshold = lab, thr if thr is not None else threshold
            runs[m].append(row)
    background = None
    bg = os.path.join(scene_dir, "compare", f"{a.preset}-seed{seeds[0]}", "background_scores.json")
    if os.path.exists(bg):
        b = read_json(bg, "")
        background = {"psnr": [lv["psnr"] for lv in b["levels"]],
                      "ssim": [lv.get("ssim") for lv in b["levels"]],
                      "avg": {k: b["avg"].get(k) for k in ("psnr", "ssim")}}
    commit, dirty = (a.commit, False) if a.commit else git_commit(a.repo or os.path.dirname(
        os.path.abspath(a.workdir)))
    if commit is None:
        raise Error("--commit: not given and the run's repository has no git HEAD")
    if dirty:
        raise Error(f"the sources of {a.repo or a.workdir} differ from commit {commit}: "
                    "commit them (or pass --commit) so the results name what made them")
    out = {
        "format": FORMAT,
        "scene": a.scene,
        "preset": a.preset,
        "split": a.split,
        "commit": commit,
        "date": datetime.date.today().isoformat(),
        "machine": f"{os.cpu_count()} cores, {cpu_model()}",
        "seeds": seeds,
        "levels": labels,
        "background_threshold": threshold,
        "background": background,
        "runs": runs,
    }
    path = a.out or os.path.join(ROOT, "pipelines", "results", a.scene, f"{a.preset}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_atomic(path, json.dumps(out, indent=1) + "\n")
    print(f"wrote {os.path.relpath(path)}: {len(methods)} methods × {len(seeds)} seeds, "
          f"commit {commit}")


def collect_speed(a):
    """`make bench`'s report and peer steps (lines `RESULT framework=… config=… ms_step_median=…`
    as the JAX peer prints them) → pipelines/results/speed.json."""
    bench = read_json(a.bench, "run `make bench` first")
    peers = []
    for path in a.peer or []:
        with open(path) as f:
            for line in f:
                if not line.startswith("RESULT "):
                    continue
                kv = dict(x.split("=", 1) for x in line.split()[1:] if "=" in x)
                peers.append({"framework": kv["framework"], "config": kv["config"],
                              "step_s": float(kv["ms_step_median"]) / 1e3,
                              "gflops": float(kv["gflops"])})
    commit, dirty = (a.commit, False) if a.commit else git_commit(ROOT)
    if dirty:
        raise Error(f"the sources differ from commit {commit}: commit them (or pass --commit)")
    rows = []
    for x in bench["rows"]:
        def best(c, suffix=""):
            return max(c[f"{k}_gflops{suffix}"] for k in ("gemm", "gemm_blocked", "kernel",
                                                          "kernel_blocked"))
        own = 0.5 * (best(x["own_ceiling_before"]) + best(x["own_ceiling_after"]))
        rows.append({k: x[k] for k in ("arch", "method", "shards", "threads", "samples_per_step",
                                       "step_best_s", "step_gflops", "render_rays_per_s")}
                    | {"step_s": x["step"]["total"], "own_ceiling_gflops": own})
    out = {"format": FORMAT, "commit": commit, "date": datetime.date.today().isoformat(),
           "machine": f"{os.cpu_count()} cores, {cpu_model()}", "threads": bench["threads"],
           "sgemm_gflops": bench["sgemm_gflops"], "rows": rows, "peers": peers}
    path = a.out or os.path.join(ROOT, "pipelines", "results", "speed.json")
    write_atomic(path, json.dumps(out, indent=1) + "\n")
    print(f"wrote {os.path.relpath(path)}: {len(rows)} configurations, {len(peers)} peer steps")


# ---------------------------------------------------------------------------- statistics


def mean_std(v):
    n = len(v)
    m = sum(v) / n
    s = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1)) if n > 1 else None
    return m, s


def spread(v, digits, scale=1.0):
    if not v or any(x is None for x in v):
        return "—"
    m, s = mean_std([x * scale for x in v])
    return f"{m:.{digits}f}" if s is None else f"{m:.{digits}f} ± {s:.{digits}f}"


def paired(a, b):
    """`+0.44 ± 0.16 (3/3)`, bold when every seed's difference has the mean's sign."""
    if not a or len(a) != len(b) or any(x is None for x in a + b):
        return "—"
    d = [x - y for x, y in zip(a, b)]
    m, s = mean_std(d)
    holds = sum(1 for x in d if x != 0 and (x > 0) == (m > 0))
    cell = f"{m:+.2f}" + (f" ± {s:.2f}" if s is not None else "") + f" ({holds}/{len(d)})"
    return f"**{cell}**" if m != 0 and holds == len(d) else cell


# ---------------------------------------------------------------------------- tables


def load_result(scene, preset, root):
    rel = os.path.join("pipelines", "results", scene, f"{preset}.json")
    try:
        r = read_json(os.path.join(root, rel), "")
    except Error:
        raise Error(f"{rel}: not found or not JSON (`python3 pipelines/tables.py collect "
                    f"--scene {scene} --preset {preset}` writes it)")
    if r.get("format") != FORMAT:
        raise Error(f"{rel}: format {r.get('format')}, expected {FORMAT}")
    r["_path"] = rel
    return r


def metric_of(run, metric, i):
    if i is None:
        return run["avg"].get(metric)
    return run[metric][i]


def pick_methods(r, opts):
    names = opts["methods"].split(",") if "methods" in opts else list(r["runs"])
    for m in names:
        if m not in r["runs"]:
            raise Error(f"{r['_path']}: no method '{m}' (has {', '.join(r['runs'])})")
    return names


def header(first, labels, avg=True):
    cols = [first] + labels + (["Avg"] if avg else [])
    return [f"| {' | '.join(cols)} |", "|---|" + "---:|" * (len(cols) - 1)]


def stamp(results):
    """Where a table's numbers come from: the score files, and the commit, preset, seeds,
    date and machine that made them (said once when they agree)."""
    def origin(r):
        seeds = ", ".join(str(s) for s in r["seeds"])
        return (f"commit {r['commit']}, preset `{r['preset']}`, seeds {seeds}, {r['date']}, "
                f"{r['machine']}")
    paths = ", ".join(f"`{r['_path']}`" for r in results)
    origins = []
    for r in results:
        if origin(r) not in origins:
            origins.append(origin(r))
    if len(origins) == 1:
        return f"*Generated by `make tables` from {paths} ({origins[0]}).*"
    return "*Generated by `make tables` from " + "; ".join(
        f"`{r['_path']}` ({origin(r)})" for r in results) + ".*"


def table_methods(opts, root):
    r = load_result(opts["scene"], opts["preset"], root)
    metric = opts.get("metric", "psnr")
    if metric not in ("psnr", "ssim", "lpips"):
        raise Error(f"metric={metric}: expected psnr, ssim or lpips")
    digits = 2 if metric == "psnr" else 3
    idx = list(range(len(r["levels"]))) + [None]
    lines = header("Method", r["levels"])
    for m in pick_methods(r, opts):
        cells = [spread([metric_of(run, metric, i) for run in r["runs"][m]], digits) for i in idx]
        lines.append(f"| {m} | {' | '.join(cells)} |")
    bg = r.get("background")
    if bg and metric in bg:
        cells = [f"{v:.{digits}f}" if v is not None else "—"
                 for v in bg[metric] + [bg["avg"].get(metric)]]
        lines.append(f"| *background only* | {' | '.join(cells)} |")
    return lines, [r]


def table_paired(opts, root):
    r = load_result(opts["scene"], opts["preset"], root)
    base = opts.get("baseline", "nerf")
    if base not in r["runs"]:
        raise Error(f"baseline={base}: not in {r['_path']}")
    idx = list(range(len(r["levels"]))) + [None]
    lines = header(f"Method − {base} (dB)", r["levels"])
    for m in pick_methods(r, opts):
        if m == base:
            continue
        cells = [paired([metric_of(x, "psnr", i) for x in r["runs"][m]],
                        [metric_of(x, "psnr", i) for x in r["runs"][base]]) for i in idx]
        lines.append(f"| {m} | {' | '.join(cells)} |")
    return lines, [r]


def table_spurious(opts, root):
    r = load_result(opts["scene"], opts["preset"], root)
    thr = r.get("background_threshold")
    if thr is None:
        raise Error(f"{r['_path']}: no background threshold (the split has no coverage)")
    lines = header(f"Method: % of background off by > {thr:g}", r["levels"], avg=False)
    for m in pick_methods(r, opts):
        cells = [spread([run["background_off"][i] for run in r["runs"][m]], 2, 100.0)
                 for i in range(len(r["levels"]))]
        lines.append(f"| {m} | {' | '.join(cells)} |")
    return lines, [r]


def table_cross(opts, root):
    base = opts.get("baseline", "nerf")
    methods = opts.get("methods", opts.get("method", "scale_pe")).split(",")
    results, lines = [], None
    for scene in opts["scenes"].split(","):
        r = load_result(scene, opts["preset"], root)
        for m in [base] + (methods if len(methods) == 1 else []):
            if m not in r["runs"]:
                raise Error(f"{r['_path']}: no method '{m}'")
        if lines is None:
            if len(methods) == 1:
                lines = header(f"Scene: {methods[0]} − {base} (dB)", r["levels"])
            else:
                lines = header("Scene", [f"Method − {base} (dB)"] + r["levels"])
                lines[1] = "|---|---|" + "---:|" * (len(r["levels"]) + 1)
        idx = list(range(len(r["levels"]))) + [None]
        for m in (m for m in methods if m in r["runs"]):  # rows of the methods it has
            cells = [paired([metric_of(x, "psnr", i) for x in r["runs"][m]],
                            [metric_of(x, "psnr", i) for x in r["runs"][base]]) for i in idx]
            lead = f"`{scene}`" if len(methods) == 1 else f"`{scene}` | {m}"
            lines.append(f"| {lead} | {' | '.join(cells)} |")
        results.append(r)
    for m in methods:
        if not any(m in r["runs"] for r in results):
            raise Error(f"no scene of {opts['scenes']} has method '{m}'")
    return lines, results


def table_cost(opts, root):
    r = load_result(opts["scene"], opts["preset"], root)
    lines = ["| Method | Train (s) | Render (s) | Parameters |", "|---|---:|---:|---:|"]
    for m in pick_methods(r, opts):
        runs = r["runs"][m]
        t = [x["train_seconds"] for x in runs]
        rs = [x["render_seconds"] for x in runs]
        lines.append(f"| {m} | {spread(t, 1)} | {spread(rs, 1)} | {runs[0]['params']:,} |")
    return lines, [r]


# The peer configuration of the same network as an architecture's NeRF MLP.
PEER_CONFIG = {"paper": "nerf-mlp", "cpu": "nerf-mlp-cpu"}


def table_speed(opts, root):
    path = os.path.join(root, "pipelines", "results", "speed.json")
    r = read_json(path, "`python3 pipelines/tables.py collect-speed`")
    r["_path"] = os.path.relpath(path, root)
    shards = max(x["shards"] for x in r["rows"])
    lines = ["| network | method | step (s) | fastest step (s) | GFLOP/s | % of ceiling | "
             "render rays/s | peer step (s) | peer / msnerf |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for x in r["rows"]:
        if x["shards"] != shards:
            continue
        peer = next((p for p in r["peers"] if x["method"] == "nerf"
                     and p["config"] == PEER_CONFIG.get(x["arch"])), None)
        peer_cells = (f"{peer['step_s']:.3f} ({peer['framework']})",
                      f"{peer['step_s'] / x['step_s']:.2f}×") if peer else ("—", "—")
        lines.append(f"| `{x['arch']}` | {x['method']} | {x['step_s']:.3f} | "
                     f"{x['step_best_s']:.3f} | {x['step_gflops']:.1f} | "
                     f"{100 * x['step_gflops'] / x['own_ceiling_gflops']:.0f} % | "
                     f"{x['render_rays_per_s']:,.0f} | {peer_cells[0]} | {peer_cells[1]} |")
    stamp_line = (f"*Generated by `make tables` from `{r['_path']}` (commit {r['commit']}, "
                  f"{r['date']}, {r['machine']}, {r['threads']} threads, {shards} shards; "
                  f"{r['rows'][0]['samples_per_step']:,} samples a step).*")
    return lines, stamp_line


KINDS = {"speed": (table_speed, set()),
         "methods": (table_methods, {"scene", "preset"}),
         "paired": (table_paired, {"scene", "preset"}),
         "spurious": (table_spurious, {"scene", "preset"}),
         "cross": (table_cross, {"preset", "scenes"}),
         "cost": (table_cost, {"scene", "preset"})}
OPTIONAL = {"metric", "methods", "baseline", "method"}


def render_block(spec, where, root):
    kind, *pairs = spec.split()
    if kind not in KINDS:
        raise Error(f"{where}: unknown table kind '{kind}' (expected {', '.join(KINDS)})")
    fn, required = KINDS[kind]
    opts = {}
    for p in pairs:
        if "=" not in p:
            raise Error(f"{where}: '{p}': expected key=value")
        k, v = p.split("=", 1)
        if k not in required | OPTIONAL:
            raise Error(f"{where}: unknown key '{k}' for '{kind}'")
        opts[k] = v
    missing = required - set(opts)
    if missing:
        raise Error(f"{where}: '{kind}' needs {', '.join(sorted(missing))}")
    try:
        lines, results = fn(opts, root)
    except Error as e:
        raise Error(f"{where}: {e}")
    note = results if isinstance(results, str) else stamp(results)
    return "\n".join(lines) + "\n\n" + note + "\n"


def markdown_files(root):
    files = [os.path.join(root, "README.md")]
    files += sorted(glob.glob(os.path.join(root, "docs", "**", "*.md"), recursive=True))
    return [f for f in files if os.path.exists(f)]


def write(a):
    root = os.path.abspath(a.root)
    stale, blocks = [], 0
    for path in markdown_files(root):
        with open(path) as f:
            text = f.read()
        rel = os.path.relpath(path, root)

        def replace(m):
            nonlocal blocks
            blocks += 1
            line = text.count("\n", 0, m.start()) + 1
            body = render_block(m.group("spec").strip(), f"{rel}:{line}", root)
            if body != m.group("body"):
                stale.append(f"{rel}:{line}: table '{m.group('spec').strip()}'")
            return m.group(1) + body + m.group(4)

        new = BLOCK.sub(replace, text)
        if new != text and not a.check:
            write_atomic(path, new)
    if a.check:
        if stale:
            for s in stale:
                print(f"stale: {s} differs from what `make tables` writes", file=sys.stderr)
            print(f"{len(stale)} of {blocks} generated tables are stale: run `make tables`",
                  file=sys.stderr)
            return 1
        print(f"{blocks} generated tables are up to date")
    else:
        print(f"{blocks} generated tables, {len(stale)} rewritten")
    return 0


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="a study's runs → pipelines/results/<scene>/<preset>.json")
    c.add_argument("--workdir", default="work")
    c.add_argument("--scene", required=True)
    c.add_argument("--preset", required=True)
    c.add_argument("--seeds", required=True, help="comma-separated, e.g. 0,1,2")
    c.add_argument("--methods", default="nerf,scale_raw,scale_pe,mipnerf,scale_log")
    c.add_argument("--split", default="test")
    c.add_argument("--repo", help="the repository whose binaries made the runs (default: "
                   "the one holding --workdir)")
    c.add_argument("--commit", help="the commit the binaries were built from (default: "
                   "the repository's HEAD, refused if its sources differ)")
    c.add_argument("--out", help="default pipelines/results/<scene>/<preset>.json")
    b = sub.add_parser("collect-speed", help="make bench's report and peer steps → "
                       "pipelines/results/speed.json")
    b.add_argument("--bench", default="work/bench.json")
    b.add_argument("--peer", action="append", help="a file of the peer's RESULT lines")
    b.add_argument("--commit")
    b.add_argument("--out")
    w = sub.add_parser("write", help="rewrite every generated table of README.md and docs/")
    w.add_argument("--check", action="store_true", help="write nothing; exit 1 if any is stale")
    w.add_argument("--root", default=ROOT, help="the repository root (default: this one)")
    a = p.parse_args()
    try:
        run = {"collect": collect, "collect-speed": collect_speed, "write": write}[a.cmd]
        sys.exit(run(a))
    except Error as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
