#!/usr/bin/env python3
"""The cross-scene table of a study: for each scene and method, test PSNR per scale from
`work/<scene>/<method>/<run>/scores.json`, beside the background-only PSNR that `compare`
writes (`work/<scene>/compare/<run>/background_scores.json`), and whether the study's
ordering (scale_pe above nerf at 1/4 and 1/8) holds. Markdown on stdout.

    python3 pipelines/results_table.py --run cpu checkers alcove zoo_checker ...
    python3 pipelines/results_table.py --run cpu --ssim --times checkers checkers_400 ...

--ssim adds SSIM per scale, --times the training and test-render seconds (from
train_summary.json and render/<split>/render_summary.json). The closing summary also says,
per scene, how far NeRF's 1/8 falls behind the best scale-conditioned method and behind
Mip-NeRF (the `study` preset's criterion: NeRF aliases where the gap is >= 1 dB).
"""
import argparse
import json
import os
import sys


def load(path):
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        return None


def collapse_note(log):
    """'stopped at iteration N' when a run's log ends in a stop (a collapse), else ''."""
    try:
        with open(log) as f:
            last = f.read().strip().splitlines()[-1]
    except (FileNotFoundError, IndexError):
        return "not trained"
    it, note = last.split(",")[0], last.split(",")[-1]
    return f"{note} at iteration {it}" if note.startswith("stopped") else "not scored"


def psnrs(scores):
    return [l["psnr"] for l in scores["levels"]]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--run", default="cpu", help="run name inside each method directory (the preset)")
    ap.add_argument("--methods", default="nerf,scale_raw,scale_pe,mipnerf")
    ap.add_argument("--work", default="work")
    ap.add_argument("--split", default="test", help="the rendered split (for --times)")
    ap.add_argument("--ssim", action="store_true", help="add SSIM per scale")
    ap.add_argument("--times", action="store_true", help="add training and render seconds")
    a = ap.parse_args()
    methods = a.methods.split(",")
    extra_head = (" SSIM Full | 1/2 | 1/4 | 1/8 |" if a.ssim else "") + (
        " train s | render s |" if a.times else "")
    extra_rule = ("---:|" * 4 if a.ssim else "") + ("---:|" * 2 if a.times else "")
    extra_blank = " |" * (extra_head.count("|"))
    print("| scene | method | PSNR Full | 1/2 | 1/4 | 1/8 |" + extra_head
          + " min margin over background (dB) | collapsed |")
    print("|---|---|---:|---:|---:|---:|" + extra_rule + "---:|---|")
    orderings = []
    gaps = []
    for scene in a.scenes:
        bg = load(os.path.join(a.work, scene, "compare", a.run, "background_scores.json"))
        if bg is None:
            print(f"| {scene} | (no compare run) | | | | |" + extra_blank + " | |")
            continue
        b = psnrs(bg)
        print(f"| {scene} | *background only* | " + " | ".join(f"{v:.2f}" for v in b) + " |"
              + extra_blank + " | |")
        per = {}
        for m in methods:
            run = os.path.join(a.work, scene, m, a.run)
            s = load(os.path.join(run, "scores.json"))
            if s is None:
                note = collapse_note(os.path.join(run, "train_log.csv"))
                print(f"| {scene} | {m} | — | — | — | — |" + extra_blank + f" — | {note} |")
                continue
            p = psnrs(s)
            per[m] = p
            summary = load(os.path.join(run, "train_summary.json")) or {}
            margin = min(x - y for x, y in zip(p, b))
            flag = "yes" if summary.get("collapsed") else ""
            extra = ""
            if a.ssim:
                extra += " " + " | ".join(f"{l['ssim']:.4f}" for l in s["levels"]) + " |"
            if a.times:
                rs = load(os.path.join(run, "render", a.split, "render_summary.json")) or {}
                extra += f" {summary.get('elapsed_seconds', float('nan')):.1f} |"
                extra += f" {rs.get('seconds', float('nan')):.1f} |"
            print(f"| {scene} | {m} | " + " | ".join(f"{v:.2f}" for v in p) + " |" + extra
                  + f" {margin:+.2f} | {flag} |")
        if "nerf" in per:
            conditioned = [per[m][3] for m in ("scale_raw", "scale_pe", "scale_log") if m in per]
            gaps.append((scene, max(conditioned) - per["nerf"][3] if conditioned else None,
                         per["mipnerf"][3] - per["nerf"][3] if "mipnerf" in per else None))
        if "nerf" in per and "scale_pe" in per:
            d4, d8 = per["scale_pe"][2] - per["nerf"][2], per["scale_pe"][3] - per["nerf"][3]
            orderings.append((scene, d4, d8))
    if orderings:
        print("\nscale_pe − nerf at 1/4 and 1/8 (dB; the study's ordering holds where both are > 0):\n")
        for scene, d4, d8 in orderings:
            ok = "holds" if d4 > 0 and d8 > 0 else "does not hold"
            print(f"- {scene}: {d4:+.2f} / {d8:+.2f} ({ok})")
    if gaps:
        print("\nNeRF's 1/8 behind the best scale-conditioned method / behind Mip-NeRF (dB; "
              "NeRF aliases where >= 1):\n")
        fmt = lambda g: "n/a" if g is None else f"{g:+.2f}"
        for scene, gc, gm in gaps:
            print(f"- {scene}: {fmt(gc)} / {fmt(gm)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
