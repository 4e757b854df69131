#!/usr/bin/env python3
"""A peer baseline beside depthprior: OpenCV LINEMOD on the same cross-validation splits.

What it does, in one run (docs/peer.md has the commands and the measured table):

1. Runs our release binary, `depthprior eval --dataset D (--folds K | --group-by FIELD)
   <our flags> --splits-out S --detections-out DET --out REPORT`, so that both detectors see
   exactly the same splits (with `--reuse` it reads those three files from an earlier run
   in `--work` instead, and LINEMOD's detections from `linemod.json` there when they were
   made on the same splits and threshold).
2. Checks this script's AP code against ours: it scores every run in DET (our final
   detections per test frame) with the Python AP below and compares the result with the AP
   our binary reported for the same detections. A difference above 1e-4 stops the script.
3. For each split, trains one OpenCV LINEMOD detector (`cv2.linemod.getDefaultLINEMOD()`:
   colour gradients + depth normals, two pyramid levels, T = 5, 8) with one template per
   non-suspect ground-truth object of the split's training frames: the frame's colour image
   and depth (mm), and the object's instance mask. LINEMOD is trained from masks; ours is
   not given the masks at detection time, and neither is LINEMOD.
4. Runs it on the split's test frames: `match` at a similarity threshold (`--threshold`,
   percent), each match's box is its template's training box moved to the match position,
   score = similarity / 100, greedy NMS per class at IoU 0.5, at most 100 boxes per class
   and frame. Time per frame = `match` + box making + NMS (not file reading), median.
5. Scores LINEMOD with the same AP code, pooled over every test frame like ours, and prints
   one table: class, boxes, our AP (each of our runs), LINEMOD AP, and ms per frame.

The AP rule (a reimplementation of `src/eval/mod.rs`, checked in step 2): per frame and
class, detections in descending score order (ties in input order) each take the not yet
matched ground-truth box of their class with the highest IoU >= 0.5 (ties: the first); a
suspect box makes the detection ignored (neither TP nor FP; suspect boxes are never used
up); a normal box makes it a TP and is used up; no such box, an FP. The PR curve has one
point per distinct score; AP is the area under the precision envelope (max precision at
recall >= r) over recall [0, 1] (VOC all-point). The mean runs over the classes that have a
model (ours) or a template (LINEMOD) and at least one non-suspect box. IoU and box
arithmetic are float32, as ours.

Set-up (once; outside `cargo test` and `.ci/run`):

    python3 -m venv .venv-peer
    .venv-peer/bin/pip install -r scripts/peer-requirements.txt
    cargo build --release
    .venv-peer/bin/python scripts/peer_linemod.py --dataset ../shared/data/mosd-learn --folds 5
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

IOU = 0.5


# ------------------------------------------------------------------------------ AP (ours)


def iou(a, b) -> np.float32:
    """IoU of two xyxy boxes in float32, as `BBox::iou`."""
    f = np.float32
    a = [f(v) for v in a]
    b = [f(v) for v in b]
    z = f(0.0)

    def area(r):
        return max(r[2] - r[0], z) * max(r[3] - r[1], z)

    w = max(min(a[2], b[2]) - max(a[0], b[0]), z)
    h = max(min(a[3], b[3]) - max(a[1], b[1]), z)
    inter = w * h
    union = area(a) + area(b) - inter
    return z if union <= z else inter / union


def match_frame(gt, dets, thr=IOU):
    """Outcome ('tp', 'fp', 'ignored') of every detection of one frame, indexed like `dets`.

    gt: list of (class, box, suspect); dets: list of (class, box, score)."""
    order = sorted(range(len(dets)), key=lambda i: (-dets[i][2], i))
    used = [False] * len(gt)
    out = ["fp"] * len(dets)
    thr = np.float32(thr)
    for i in order:
        c, box, _ = dets[i]
        best = None
        for j, (gc, gbox, _) in enumerate(gt):
            if used[j] or gc != c:
                continue
            o = iou(box, gbox)
            if o >= thr and (best is None or o > best[1]):
                best = (j, o)
        if best is None:
            out[i] = "fp"
        elif gt[best[0]][2]:
            out[i] = "ignored"
        else:
            used[best[0]] = True
            out[i] = "tp"
    return out


def ap_from_scored(scored, npos):
    """All-point AP from (score, is_tp) pairs, one PR point per distinct score."""
    if npos == 0:
        return 0.0
    s = sorted(scored, key=lambda x: -x[0])
    curve = []
    tp = fp = 0
    i = 0
    while i < len(s):
        score = s[i][0]
        while i < len(s) and s[i][0] == score:
            if s[i][1]:
                tp += 1
            else:
                fp += 1
            i += 1
        curve.append((np.float32(tp / npos), np.float32(tp / (tp + fp))))
    env = [p for _, p in curve]
    for k in range(len(env) - 2, -1, -1):
        env[k] = max(env[k], env[k + 1])
    ap, prev = 0.0, 0.0
    for k, (r, _) in enumerate(curve):
        ap += (float(r) - prev) * float(env[k])
        prev = float(r)
    return ap


def evaluate(frames, modelled, thr=IOU):
    """frames: list of (gt, dets). Returns ({class: (ap, npos, ndets)}, mean over evaluated)."""
    npos = defaultdict(int)
    ndet = defaultdict(int)
    scored = defaultdict(list)
    for gt, dets in frames:
        for c, _, suspect in gt:
            if not suspect:
                npos[c] += 1
        for (c, _, score), o in zip(dets, match_frame(gt, dets, thr)):
            ndet[c] += 1
            if o != "ignored":
                scored[c].append((score, o == "tp"))
    classes = {}
    for c in sorted(set(npos) | set(ndet) | set(modelled)):
        classes[c] = (ap_from_scored(scored[c], npos[c]), npos[c], ndet[c])
    evaluated = [c for c in classes if classes[c][1] > 0 and c in modelled]
    mean = sum(classes[c][0] for c in evaluated) / len(evaluated) if evaluated else 0.0
    return classes, mean, evaluated


# ------------------------------------------------------------------------------ dataset


class Dataset:
    def __init__(self, root: Path):
        self.root = root
        coco = json.loads((root / "annotations.json").read_text())
        self.cats = {c["id"]: c["name"] for c in coco["categories"]}
        self.images = {im["file_name"]: im for im in coco["images"]}
        self.anns = defaultdict(list)
        for a in coco["annotations"]:
            self.anns[a["image_id"]].append(a)

    def gt(self, file_name):
        """(class, xyxy box, suspect) of every box of a frame, as our `gt_of`."""
        im = self.images[file_name]
        out = []
        for a in self.anns[im["id"]]:
            c = self.cats.get(a["category_id"])
            if c is None:
                continue
            x, y, w, h = (np.float32(v) for v in a["bbox"])
            out.append((c, (x, y, x + w, y + h), bool(a.get("suspect", False))))
        return out

    def load(self, file_name):
        """(BGR uint8, depth uint16 mm, instance mask uint8 or None) of a frame."""
        import cv2

        im = self.images[file_name]
        bgr = cv2.imread(str(self.root / im["file_name"]), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(self.root / im["depth_file"]), cv2.IMREAD_UNCHANGED)
        scale = im.get("depth_scale") or 0.001
        depth = np.clip(np.rint(raw.astype(np.float64) * scale * 1000.0), 0, 65535).astype(
            np.uint16
        )
        mask = None
        if im.get("mask_file"):
            mask = cv2.imread(str(self.root / im["mask_file"]), cv2.IMREAD_UNCHANGED)
        return bgr, depth, mask


# ------------------------------------------------------------------------------ LINEMOD


def nms(dets, thr=IOU, cap=100):
    """Greedy NMS of one class's (box, score) list, highest score first."""
    keep = []
    for box, score in sorted(dets, key=lambda d: -d[1]):
        if all(iou(box, k[0]) <= thr for k in keep):
            keep.append((box, score))
            if len(keep) >= cap:
                break
    return keep


def train_linemod(ds: Dataset, train_files, log):
    """One LINEMOD detector with a template per non-suspect object of the training frames.

    Returns (detector, {(class, template_id): box offsets from the template origin})."""
    import cv2

    det = cv2.linemod.getDefaultLINEMOD()
    offsets = {}
    tried = ok = 0
    for fn in train_files:
        im = ds.images[fn]
        bgr, depth, mask = ds.load(fn)
        if mask is None:
            raise SystemExit(f"{fn}: LINEMOD's templates need the instance mask (mask_file)")
        for a in ds.anns[im["id"]]:
            c = ds.cats.get(a["category_id"])
            if c is None or a.get("suspect", False) or "mask_value" not in a:
                continue
            m = np.where(mask == a["mask_value"], 255, 0).astype(np.uint8)
            tried += 1
            tid, bb = det.addTemplate([bgr, depth], c, m)
            if tid < 0:
                continue
            ok += 1
            x, y, w, h = a["bbox"]
            bx, by = bb[0], bb[1]
            offsets[(c, tid)] = (x - bx, y - by, x + w - bx, y + h - by)
    log(f"  LINEMOD: {ok} of {tried} objects gave a template, classes {sorted(det.classIds())}")
    return det, offsets


def detect_linemod(det, offsets, bgr, depth, threshold):
    """(detections [(class, box, score)], ms) of one frame."""
    t = time.perf_counter()
    matches, _ = det.match([bgr, depth], threshold)
    per = defaultdict(list)
    for m in matches:
        off = offsets.get((m.class_id, m.template_id))
        if off is None:
            continue
        box = (m.x + off[0], m.y + off[1], m.x + off[2], m.y + off[3])
        per[m.class_id].append((box, m.similarity / 100.0))
    out = []
    for c in sorted(per):
        out.extend((c, b, s) for b, s in nms(per[c]))
    return out, (time.perf_counter() - t) * 1e3


# ------------------------------------------------------------------------------ main


def run_ours(args, work: Path, log):
    splits, dets, report = work / "splits.json", work / "detections.json", work / "report.json"
    if args.reuse and all(p.is_file() for p in (splits, dets, report)):
        log(f"reusing our run in {work}")
        return
    cmd = [args.binary, "eval", "--dataset", str(args.dataset)]
    cmd += ["--folds", str(args.folds)] if args.folds else ["--group-by", args.group_by]
    cmd += shlex.split(args.ours_args)
    cmd += ["--splits-out", str(splits), "--detections-out", str(dets), "--out", str(report)]
    log("ours: " + " ".join(shlex.quote(c) for c in cmd))
    with open(work / "ours.log", "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        raise SystemExit(f"our eval failed (exit {r.returncode}); see {work / 'ours.log'}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", type=Path, required=True)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--folds", type=int)
    g.add_argument("--group-by")
    p.add_argument("--binary", default="target/release/depthprior")
    p.add_argument(
        "--ours-args",
        default="--boost --ransac-plane",
        help="our eval's other flags (default: the shipped pipeline)",
    )
    p.add_argument("--work", type=Path, help="folder for our files (default /tmp/peer-<protocol>)")
    p.add_argument(
        "--reuse",
        action="store_true",
        help="reuse our files in --work, and LINEMOD's detections (linemod.json) made on the same splits and threshold, if present",
    )
    p.add_argument("--threshold", type=float, default=60.0, help="LINEMOD similarity, percent")
    p.add_argument("--only-splits", help="comma-separated split names (a labelled subset)")
    p.add_argument(
        "--linemod-only",
        action="store_true",
        help="LINEMOD alone on the splits in --work/splits.json (no run of ours, no AP check)",
    )
    args = p.parse_args()

    proto = f"folds{args.folds}" if args.folds else f"group-{args.group_by}"
    work = args.work or Path(f"/tmp/peer-{proto}")
    work.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if args.linemod_only:
        ours_runs, detfile = [], {"runs": [], "iou": IOU}
    else:
        run_ours(args, work, log)
        report = json.loads((work / "report.json").read_text())
        ours_runs = report["runs"] if "runs" in report else [report]
        detfile = json.loads((work / "detections.json").read_text())
    ds = Dataset(args.dataset)
    splits = json.loads((work / "splits.json").read_text())

    # 2. Our AP code in Python against our binary's, on our detections.
    worst = 0.0
    for r in detfile["runs"]:
        frames = [
            (ds.gt(f["file_name"]), [(d["class"], d["bbox"], d["score"]) for d in f["detections"]])
            for f in r["frames"]
        ]
        classes, mean, _ = evaluate(frames, set(r["modelled"]), detfile["iou"])
        for c, v in r["classes"].items():
            worst = max(worst, abs(classes[c][0] - v["ap"]))
        worst = max(worst, abs(mean - r["mean_ap"]))
    if detfile["runs"]:
        log(f"AP check: Python against depthprior on our detections, largest difference {worst:.2e}")
    if worst > 1e-4:
        raise SystemExit("the two AP implementations disagree")

    # 3–4. LINEMOD per split.
    import cv2

    only = set(args.only_splits.split(",")) if args.only_splits else None
    used = [s["name"] for s in splits if not only or s["name"] in only]
    cache = work / "linemod.json"
    key = {"threshold": args.threshold, "splits": [s for s in splits if s["name"] in used]}
    old = json.loads(cache.read_text()) if args.reuse and cache.is_file() else None
    if old is not None and old["key"] == key:
        # LINEMOD's own earlier run on these very splits and threshold.
        log(f"reusing LINEMOD's detections in {cache}")
        modelled = set(old["modelled"])
        lm_frames = [
            (f["file_name"], f["split"], ds.gt(f["file_name"]), [tuple(d) for d in f["detections"]])
            for f in old["frames"]
        ]
        lm_ms = old["ms"]
    else:
        lm_frames, lm_ms, modelled = [], [], set()
        for s in key["splits"]:
            log(f"split {s['name']}: {len(s['train'])} train, {len(s['test'])} test frames")
            det, offsets = train_linemod(ds, s["train"], log)
            modelled |= set(det.classIds())
            for fn in s["test"]:
                bgr, depth, _ = ds.load(fn)
                dets, ms = detect_linemod(det, offsets, bgr, depth, args.threshold)
                lm_frames.append((fn, s["name"], ds.gt(fn), dets))
                lm_ms.append(ms)
        cache.write_text(
            json.dumps(
                {
                    "key": key,
                    "modelled": sorted(modelled),
                    "ms": lm_ms,
                    "frames": [
                        {
                            "file_name": fn,
                            "split": sp,
                            "detections": [[c, [float(v) for v in b], float(sc)] for c, b, sc in d],
                        }
                        for fn, sp, _, d in lm_frames
                    ],
                }
            )
        )
    lm_classes, lm_mean, lm_eval = evaluate([(g, d) for _, _, g, d in lm_frames], modelled)

    # Ours, restricted to the same splits when --only-splits picks some.
    ours = []
    for r in detfile["runs"]:
        fr = [f for f in r["frames"] if only is None or f["split"] in only]
        frames = [
            (ds.gt(f["file_name"]), [(d["class"], d["bbox"], d["score"]) for d in f["detections"]])
            for f in fr
        ]
        cl, mean, ev = evaluate(frames, set(r["modelled"]))
        ms = next((o["ms_per_frame"] for o in ours_runs if o["run"] == r["run"]), float("nan"))
        ours.append((r["run"], cl, mean, ms))

    # 5. The table.
    classes = sorted(set(lm_eval) | {c for _, cl, _, _ in ours for c in cl if cl[c][1] > 0})
    head = ["class", "boxes"] + [f"ours ({n})" for n, _, _, _ in ours] + ["LINEMOD"]
    print(f"\nprotocol: {proto}; splits: {', '.join(used)}; LINEMOD threshold {args.threshold:g}")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for c in classes:
        boxes = lm_classes.get(c, (0, 0, 0))[1]
        row = [c, str(boxes)]
        for _, cl, _, _ in ours:
            row.append(f"{cl[c][0]:.3f}" if c in cl else "–")
        row.append(f"{lm_classes[c][0]:.3f}" if c in lm_classes and c in modelled else "– (no template)")
        print("| " + " | ".join(row) + " |")
    print("| " + " | ".join(["**mean**", ""] + [f"**{m:.3f}**" for _, _, m, _ in ours] + [f"**{lm_mean:.3f}**"]) + " |")
    ms_row = ["median ms/frame", ""] + [f"{ms:.0f}" for _, _, _, ms in ours] + [f"{np.median(lm_ms):.0f}"]
    print("| " + " | ".join(ms_row) + " |")
    out = {
        "protocol": proto,
        "splits": used,
        "threshold": args.threshold,
        "linemod": {
            "classes": {c: {"ap": v[0], "gt": v[1], "detections": v[2]} for c, v in lm_classes.items()},
            "mean_ap": lm_mean,
            "evaluated": lm_eval,
            "median_ms_per_frame": float(np.median(lm_ms)),
            "opencv": cv2.__version__,
        },
        "ours": [
            {"run": n, "classes": {c: v[0] for c, v in cl.items()}, "mean_ap": m, "median_ms_per_frame": ms}
            for n, cl, m, ms in ours
        ],
        "ap_check_max_difference": worst,
    }
    (work / "peer.json").write_text(json.dumps(out, indent=2) + "\n")
    log(f"→ {work / 'peer.json'}")


if __name__ == "__main__":
    main()
