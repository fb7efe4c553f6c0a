#!/usr/bin/env python
"""Train the Enc metric's ViT encoder, self-supervised, and write callibench/assets/enc/.

Data: characters of the stroke data in GB2312 level 1 minus every test-set character
(``test_characters()``; the script refuses to run when no test set is built, since it could
not exclude them), ``pool.n_chars`` of them drawn with the config's seed. Each is rendered
from every source in ``pool.sources`` ("kaiti": the stroke data's own outlines, "clerical":
the synthetic clerical treatment, and the four @fontsource calligraphy fonts), fitted to the
cell by the 85% rule on the 256 px canvas. Each (character, source) render is one instance;
for it ``pool.views`` appearance-treated views (seeded) and one eroded view (erosion radius
drawn from ``pool.erode_radius_px`` at 256 px, then its own appearance treatment) are made
and resized to the encoder input. The pool is cached under ``<data>/enc-pool/``.

Objective (InfoNCE, SimCLR-style, temperature ``train.temperature``): two appearance views
of the same instance are the positive pair; the negatives of an anchor are every other
instance's views in the batch, plus, as explicit hard negatives, a view of every instance in
the batch shifted by ``train.shift_frac`` of the cell in a random direction and every
instance's eroded view (the anchor's own shifted and eroded copies included). Views of the
same character from another source are left out of the anchor's negatives (neither pushed
apart nor pulled together).

Usage:
    nice python scripts/train_enc.py --config callibench/assets/enc/train_config.json [--out DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

FONT_SOURCES = {
    "ma-shan-zheng": "MA_SHAN_ZHENG",
    "long-cang": "LONG_CANG",
    "zhi-mang-xing": "ZHI_MANG_XING",
    "liu-jian-mao-cao": "LIU_JIAN_MAO_CAO",
}

_fonts: dict = {}


def _render(char: str, source: str) -> np.ndarray | None:
    """One clean render (256, 256) float32 coverage of ``char`` from ``source``, or None."""
    from callibench.canvas import DEFAULT_CANVAS
    from callibench.data.fontdata import fetch
    from callibench.data.fontdata.clerical import render_clerical
    from callibench.data.fontdata.fit import fit_image
    from callibench.data.fontdata.glyphs import FontSource, check_glyph, is_blank, render_glyph
    from callibench.data.fontdata.raster import fill_contours_mm
    from callibench.data.fontdata.strokes import stroke_outlines_mm

    if source == "kaiti":
        outlines, _ = stroke_outlines_mm(char, DEFAULT_CANVAS)
        img = fill_contours_mm([c for s in outlines for c in s], DEFAULT_CANVAS)
        return None if is_blank(img) else fit_image(img, DEFAULT_CANVAS)
    if source == "clerical":
        return render_clerical(char, DEFAULT_CANVAS)
    if source not in _fonts:
        pkg, _ = fetch.ensure_package(getattr(fetch, FONT_SOURCES[source]), verify=False)
        _fonts[source] = FontSource.from_fontsource(pkg)
    img = render_glyph(_fonts[source], char, DEFAULT_CANVAS)
    return img if img is not None and check_glyph(img).ok else None


def _instance(args: tuple[str, str, int, int, list[int], int]) -> np.ndarray | None:
    """(views + 1, S, S) float16: appearance views, then one eroded view; None if unrenderable."""
    from callibench.data.fontdata.appearance import apply_appearance
    from callibench.metrics.enc.perturb import erode_image

    import cv2

    char, source, seed, views, erode_rng, image_px = args
    img = _render(char, source)
    if img is None:
        return None
    rng = np.random.default_rng(seed)
    out = [apply_appearance(img, int(rng.integers(2**31))) for _ in range(views)]
    r = int(rng.integers(erode_rng[0], erode_rng[1] + 1))
    out.append(apply_appearance(erode_image(img, r), int(rng.integers(2**31))))
    small = [cv2.resize(o, (image_px, image_px), interpolation=cv2.INTER_AREA) for o in out]
    return np.stack(small).astype(np.float16)


def select_chars(cfg: dict) -> tuple[list[str], set[str]]:
    """The training characters (GB2312 level 1 of the stroke data minus every test-set
    character, ``pool.n_chars`` of them in a seeded order) and the excluded test characters."""
    from callibench.data.fontdata.sets import candidate_chars, test_characters

    excluded = test_characters()
    if not excluded:
        raise SystemExit("no test set is built, so the test characters cannot be excluded; run `callibench data prepare` first")
    cands = [c for c in candidate_chars() if c not in excluded]
    rng = np.random.default_rng(cfg["seed"])
    chars = [cands[i] for i in rng.permutation(len(cands))[: cfg["pool"]["n_chars"]]]
    if set(chars) & excluded:
        raise AssertionError("a test character entered the training pool")
    return chars, excluded


def build_pool(cfg: dict, data_root: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """The training pool: views (N, V + 1, S, S) float16 coverage, char ids (N,), and metadata."""
    from tqdm import tqdm

    chars, excluded = select_chars(cfg)
    p = cfg["pool"]
    key = hashlib.sha256(json.dumps([cfg["seed"], p, cfg["model"]["image_px"], chars], sort_keys=True).encode()).hexdigest()[:16]
    cache = data_root / "enc-pool" / f"pool-{key}.npz"
    meta = {"n_chars": len(chars), "excluded_test_chars": len(excluded),
            "excluded_sha256": hashlib.sha256("".join(sorted(excluded)).encode()).hexdigest(),
            "sources": p["sources"], "pool_key": key, "chars": "".join(chars)}
    if cache.is_file():
        z = np.load(cache)
        print(f"pool: cached {cache}")
        return z["views"], z["char_ids"], {**meta, "instances": int(len(z["char_ids"]))}
    jobs = []
    for ci, ch in enumerate(chars):
        for si, src in enumerate(p["sources"]):
            jobs.append(((ch, src, int(cfg["seed"] * 1_000_003 + ci * 101 + si), p["views"], p["erode_radius_px"],
                          cfg["model"]["image_px"]), ci))
    views, ids = [], []
    t0 = time.time()
    with ProcessPoolExecutor(max_workers=p["workers"]) as ex:
        for (args, ci), v in tqdm(zip(jobs, ex.map(_instance, [j[0] for j in jobs], chunksize=16)),
                                  total=len(jobs), desc="pool", unit="inst"):
            if v is not None:
                views.append(v)
                ids.append(ci)
    V, I = np.stack(views), np.asarray(ids, dtype=np.int64)
    print(f"pool: {len(I)} instances of {len(chars)} characters in {time.time() - t0:.0f} s")
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_name(cache.stem + f".tmp-{os.getpid()}.npz")
    np.savez(tmp, views=V, char_ids=I)
    os.replace(tmp, cache)
    return V, I, {**meta, "instances": int(len(I))}


def _shift_batch(x, frac_lo: float, frac_hi: float, gen):
    """Shift each (B, 1, S, S) coverage image by a random fraction of the cell in a random direction."""
    import torch
    import torch.nn.functional as F

    B = x.shape[0]
    mag = frac_lo + (frac_hi - frac_lo) * torch.rand(B, generator=gen)
    ang = 2 * math.pi * torch.rand(B, generator=gen)
    theta = torch.zeros(B, 2, 3)
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0
    # affine_grid works in [-1, 1] (2 units per cell edge): a shift of f cells is 2 f there,
    # and the sampling grid moves opposite to the image.
    theta[:, 0, 2] = -2 * mag * torch.cos(ang)
    theta[:, 1, 2] = -2 * mag * torch.sin(ang)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def train(cfg: dict, views: np.ndarray, char_ids: np.ndarray, init: Path | None = None) -> tuple[object, dict]:
    """Train the ViT on the pool, from random weights or from ``init`` (a safetensors file of
    the same architecture, to continue a run); returns (model, training summary)."""
    import torch
    import torch.nn.functional as F

    from callibench.metrics.enc.model import ViT, ViTConfig

    t = cfg["train"]
    torch.manual_seed(cfg["seed"])
    torch.set_num_threads(int(t["threads"]))
    gen = torch.Generator().manual_seed(cfg["seed"])
    model = ViT(ViTConfig.from_dict(cfg["model"]))
    if init is not None:
        from safetensors.torch import load_file

        model.load_state_dict(load_file(str(init)))
    n_params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=t["lr"], weight_decay=t["weight_decay"])
    pool = torch.from_numpy(views)  # (N, V + 1, S, S) float16
    cid = torch.from_numpy(char_ids)
    N, V1 = pool.shape[:2]
    V = V1 - 1
    B, tau = int(t["batch"]), float(t["temperature"])
    steps, t0, log = int(t["steps"]), time.time(), []
    print(f"train: {n_params} parameters, {N} instances, batch {B}, up to {steps} steps / {t['max_minutes']} min")
    ema = None
    step = 0
    for step in range(1, steps + 1):
        # Cosine decay over the run's progress: steps done or time used, whichever is further
        # along, so a run cut by max_minutes still ends at a low learning rate.
        progress = min(1.0, max(step / steps, (time.time() - t0) / (60 * t["max_minutes"])))
        lr = t["lr"] * min(1.0, step / t["warmup_steps"]) * 0.5 * (1 + math.cos(math.pi * progress))
        for g in opt.param_groups:
            g["lr"] = lr
        idx = torch.randperm(N, generator=gen)[:B]
        va = torch.randint(0, V, (B,), generator=gen)
        vb = (va + torch.randint(1, V, (B,), generator=gen)) % V
        vc = torch.randint(0, V, (B,), generator=gen)
        a = pool[idx, va].float()[:, None]
        b = pool[idx, vb].float()[:, None]
        s = _shift_batch(pool[idx, vc].float()[:, None], t["shift_frac"][0], t["shift_frac"][1], gen)
        e = pool[idx, V].float()[:, None]
        z = F.normalize(model(torch.cat([a, b, s, e]) * 2 - 1), dim=1)
        za, zb, zs, ze = z.split(B)
        same = cid[idx][:, None] == cid[idx][None, :]  # same character (any source), incl. self
        eye = torch.eye(B, dtype=torch.bool)
        block = same & ~eye  # other-source views of the same character: left out
        loss = 0.0
        for anc, oth in ((za, zb), (zb, za)):
            cand = torch.cat([oth, anc, zs, ze])  # (4B, D); positive of row i is column i
            logits = anc @ cand.T / tau
            mask = torch.cat([block, same, torch.zeros(B, 2 * B, dtype=torch.bool)], dim=1)  # self in 'anc' block
            logits = logits.masked_fill(mask, float("-inf"))
            loss = loss + F.cross_entropy(logits, torch.arange(B)) / 2
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        with torch.no_grad():
            pos = (za * zb).sum(1)
            acc = float(((pos > (za * zs).sum(1)) & (pos > (za * ze).sum(1))).float().mean())
        lv = float(loss.detach())
        ema = lv if ema is None else 0.9 * ema + 0.1 * lv
        if step % t["log_every"] == 0 or step == 1:
            el = time.time() - t0
            log.append({"step": step, "loss": round(lv, 4), "loss_ema": round(ema, 4),
                        "hard_neg_acc": round(acc, 3), "lr": lr, "elapsed_s": round(el, 1)})
            print(f"step {step:4d} loss {lv:.4f} (ema {ema:.4f}) hard-neg acc {acc:.2f} lr {lr:.2e} {el:.0f} s",
                  flush=True)
        if progress >= 1.0 and step < steps:
            print(f"train: time limit of {t['max_minutes']} min reached at step {step}")
            break
    model.eval()
    return model, {"steps": step, "train_seconds": round(time.time() - t0, 1), "final_loss_ema": round(ema or 0.0, 4),
                   "parameters": n_params, "log": log}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=str(REPO / "callibench/assets/enc/train_config.json"))
    ap.add_argument("--out", default=str(REPO / "callibench/assets/enc"), help="folder for config.json + model.safetensors")
    ap.add_argument("--data", default=None, help="font data directory (default: $CALLIBENCH_DATA or the user cache)")
    ap.add_argument("--init", default=None, help="continue from these weights (safetensors, same architecture)")
    ap.add_argument("--pool-only", action="store_true", help="build (and cache) the training pool, then stop")
    args = ap.parse_args(argv)
    if args.data:
        os.environ["CALLIBENCH_DATA"] = args.data
    from safetensors.torch import save_file

    from callibench.data.fontdata import data_dir

    cfg = json.loads(Path(args.config).read_text("utf-8"))
    views, ids, pool_meta = build_pool(cfg, data_dir())
    if args.pool_only:
        return 0
    init = Path(args.init) if args.init else None
    previous = None
    if init is not None:
        init_sha = hashlib.sha256(init.read_bytes()).hexdigest()
        cfg_prev = init.with_name("config.json")
        if cfg_prev.is_file():
            prev = json.loads(cfg_prev.read_text("utf-8"))
            if prev.get("weights_sha256") == init_sha:
                previous = {"weights_sha256": init_sha, "training": prev.get("training"),
                            "init": prev.get("init"), "log": prev.get("log")}
        previous = previous or {"weights_sha256": init_sha}
    model, summary = train(cfg, views, ids, init)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wpath = out / "model.safetensors"
    tmp = wpath.with_name(wpath.name + ".tmp")
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp))
    os.replace(tmp, wpath)
    sha = hashlib.sha256(wpath.read_bytes()).hexdigest()
    config = {"name": cfg["name"], "weights_sha256": sha, "weights_bytes": wpath.stat().st_size,
              "model": cfg["model"], "train_config": cfg, "pool": pool_meta,
              "training": {k: v for k, v in summary.items() if k != "log"}, "log": summary["log"],
              "init": previous}
    (out / "config.json").write_text(json.dumps(config, indent=1, ensure_ascii=False) + "\n", "utf-8")
    print(f"wrote {wpath} ({wpath.stat().st_size / 1e6:.2f} MB, sha256 {sha[:12]}) and {out / 'config.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
