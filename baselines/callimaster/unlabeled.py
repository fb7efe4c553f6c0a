"""The unlabeled image set of MAE pretraining and Stage V (paper Sec. III-E.2 and III-F.5).

Two parts, never a test character:

* **Font renders** (``n_font`` images): non-test characters of the stroke data
  (:func:`callibench.data.fontdata.stroke_data_chars` minus
  :func:`callibench.data.fontdata.test_characters`, i.e. minus every built script test set),
  walked in a seeded order, drawn by every source the project fetches, in turn: the stroke
  data itself (the union of its stroke masks, Make Me a Hanzi's Kai-style outlines), the four
  calligraphy fonts of the script sets (Ma Shan Zheng, Long Cang, Zhi Mang Xing, Liu Jian Mao
  Cao, each rendered and fitted into the cell by the set rule, ``render_glyph``) and the
  synthetic clerical treatment (``render_clerical``). Each source walks the character order
  on its own and skips (and counts) a character it lacks or draws blank or as a tofu box, as
  the script sets do (``check_glyph``). The stroke-data render is fitted by the same rule
  (``fit_image``). Every image then gets the appearance treatment
  (:func:`callibench.data.fontdata.apply_appearance`, default config, seed
  ``seed * 1_000_003 + i``): paper texture, ink density, blur, dry brush, affine jitter.
* **CalliTraj-synth scans** (synthetic): the scan image of every log of the ``train`` split
  of ``synth_root`` (``splits.json``); ids of ``collected``, ``val`` and ``test`` are checked to
  be absent, and so are test characters.

Per image: ``x`` = X = [I, S, D] (:func:`callibench.data.fontdata.features.image_features`) of
the image area-resized to ``image_px``; ``target_ink`` = the same coverage at ``image_px`` (what
Stage V's rendered ink must reproduce); ``skeleton_len_mm`` = length of the skeleton of the
256 px image (:func:`.priors.skeleton_length_mm`), the reference of Omega_len: for font renders
of the clean render before the appearance treatment (dry brush and texture give the treated
image's skeleton spurs: over the 4,000 renders of the cached set the treated skeletons' 95th
percentile per source was 617-1,018 mm, the clean renders' 362-448 mm, the v2 scans' 469 mm),
for scans of the scan itself.

:func:`build_unlabeled_set` writes chunks atomically under ``cache`` (resumable) and one
final ``.npz`` reloaded on the next call.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from callibench.canvas import DEFAULT_CANVAS

from .data import resize_area

__all__ = ["UNLABELED_VERSION", "FONT_SOURCES", "UnlabeledSet", "build_unlabeled_set", "font_character_order",
           "synth_train_rows", "check_no_test_leak"]

UNLABELED_VERSION = 2  # 2: font skeleton lengths from the clean render
#: Font sources in the order images cycle through them.
FONT_SOURCES: tuple[str, ...] = ("hanzi-writer", "ma-shan-zheng", "long-cang", "zhi-mang-xing", "liu-jian-mao-cao", "clerical")
CHUNK = 200
_FORBIDDEN_SPLITS = ("collected", "val", "test")


@dataclass
class UnlabeledSet:
    """Unlabeled character images.

    Attributes:
        x: (N, 3, P, P) float16 X = [I, S, D] at P = image_px.
        target_ink: (N, P, P) float16 coverage in [0, 1] at P.
        skeleton_len_mm: (N,) skeleton length of the 256 px image, mm (font renders: of the
            clean render, before the appearance treatment).
        source: (N,) "font:<source>" or "synth:<root name>" per image (synthetic ones are the
            clerical renders and every CalliTraj-synth scan).
        ids: (N,) "<source>/<char>" for font renders, the sample id for scans.
        chars: (N,) the character of each image.
        meta: settings, counts and hashes (``synthetic_parts`` names the synthetic sources).
    """

    x: np.ndarray
    target_ink: np.ndarray
    skeleton_len_mm: np.ndarray
    source: list[str]
    ids: list[str]
    chars: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ids)

    def save(self, path: str | Path) -> Path:
        """One ``.npz``, written atomically."""
        from callibench.atomic import atomic_write

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, "wb") as f:
            np.savez_compressed(f, x=self.x.astype(np.float16), target_ink=self.target_ink.astype(np.float16),
                                skeleton_len_mm=self.skeleton_len_mm.astype(np.float64),
                                lists=np.array(json.dumps({"source": self.source, "ids": self.ids, "chars": self.chars},
                                                          ensure_ascii=False)),
                                meta=np.array(json.dumps(self.meta, ensure_ascii=False, sort_keys=True)))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "UnlabeledSet":
        """Read a file written by :meth:`save`; ValueError naming the file on a bad one."""
        path = Path(path)
        try:
            z = np.load(path, allow_pickle=False)
            lists = json.loads(str(z["lists"]))
            out = cls(x=z["x"], target_ink=z["target_ink"], skeleton_len_mm=z["skeleton_len_mm"], source=lists["source"],
                      ids=lists["ids"], chars=lists["chars"], meta=json.loads(str(z["meta"])))
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"{path}: not a readable UnlabeledSet file ({e}); delete it and rebuild with build_unlabeled_set") from e
        n = len(out.ids)
        for name in ("x", "target_ink", "skeleton_len_mm", "source", "chars"):
            if len(getattr(out, name)) != n:
                raise ValueError(f"{path}: field {name!r} has {len(getattr(out, name))} rows, 'ids' has {n}; rebuild it")
        return out

    @classmethod
    def concat(cls, parts: Sequence["UnlabeledSet"], meta: dict[str, Any], px: int) -> "UnlabeledSet":
        def cat(name: str, shape: tuple[int, ...]) -> np.ndarray:
            arrs = [getattr(p, name) for p in parts if len(p)]
            return np.concatenate(arrs) if arrs else np.zeros(shape, np.float16)

        return cls(x=cat("x", (0, 3, px, px)), target_ink=cat("target_ink", (0, px, px)),
                   skeleton_len_mm=np.concatenate([p.skeleton_len_mm for p in parts]) if parts else np.zeros(0),
                   source=[s for p in parts for s in p.source], ids=[s for p in parts for s in p.ids],
                   chars=[s for p in parts for s in p.chars], meta=meta)


def check_no_test_leak(chars: Sequence[str], data: str | Path | None = None, where: str = "unlabeled set") -> None:
    """Raise ValueError if any of ``chars`` is in a built script test set, or FileNotFoundError
    when no test set is built (test characters unknown, so they could leak)."""
    from callibench.data.fontdata import test_characters

    test = test_characters(data)
    if not test:
        raise FileNotFoundError(f"{where}: no script test sets are built, so test characters cannot be kept out; "
                                "run `callibench data prepare`")
    leak = sorted(set(chars) & test)
    if leak:
        raise ValueError(f"{where} contains test characters {leak[:5]} ({len(leak)} in all); they must stay out of training")


def font_character_order(seed: int = 0, data: str | Path | None = None) -> list[str]:
    """The order the font sources walk: the stroke data's characters minus every test
    character, permuted by ``numpy.random.default_rng([seed, 77])``."""
    from callibench.data.fontdata import stroke_data_chars, test_characters

    test = test_characters(data)
    pool = [c for c in stroke_data_chars(data) if c not in test]
    order = np.random.default_rng([int(seed), 77]).permutation(len(pool))
    return [pool[i] for i in order]


class _Renderer:
    """Renders (char) for one font source on the default canvas, or None when it cannot (counted)."""

    def __init__(self, name: str, data: str | Path | None) -> None:
        from callibench.data.fontdata import fetch
        from callibench.data.fontdata.glyphs import FontSource, render_notdef

        self.name, self.data, self.font, self.notdef = name, data, None, None
        pins = {"ma-shan-zheng": fetch.MA_SHAN_ZHENG, "long-cang": fetch.LONG_CANG,
                "zhi-mang-xing": fetch.ZHI_MANG_XING, "liu-jian-mao-cao": fetch.LIU_JIAN_MAO_CAO}
        if name in pins:
            pkg, _ = fetch.ensure_package(pins[name], data, verify=False)
            self.font = FontSource.from_fontsource(pkg)
            self.notdef = render_notdef(self.font, DEFAULT_CANVAS)
        elif name not in ("hanzi-writer", "clerical"):
            raise ValueError(f"unknown font source {name!r}; known: {FONT_SOURCES}")

    def render(self, char: str) -> tuple[np.ndarray | None, str]:
        from callibench.data.fontdata import fit_image, load_character
        from callibench.data.fontdata.clerical import render_clerical
        from callibench.data.fontdata.glyphs import check_glyph, render_glyph

        try:
            if self.name == "hanzi-writer":
                image, in_cmap = fit_image(load_character(char, DEFAULT_CANVAS, self.data).ink), True
            elif self.name == "clerical":
                image, in_cmap = render_clerical(char, DEFAULT_CANVAS, data=self.data), True
            else:
                in_cmap = self.font.has(char)
                image = render_glyph(self.font, char, DEFAULT_CANVAS) if in_cmap else None
        except (KeyError, ValueError):
            return None, "unreadable"
        status = check_glyph(image, self.notdef, in_cmap=in_cmap)
        return (image, "ok") if status.ok else (None, status.status)


def _features_row(image256: np.ndarray, px: int, geometry256: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """X and target at ``px`` of ``image256``; skeleton length of ``geometry256`` (default the image itself)."""
    from callibench.data.fontdata.features import image_features

    from .priors import skeleton_length_mm

    img = np.clip(np.asarray(image256, np.float32), 0.0, 1.0)
    geo = img if geometry256 is None else np.clip(np.asarray(geometry256, np.float32), 0.0, 1.0)
    small = np.clip(resize_area(img, px), 0.0, 1.0)
    return image_features(small).astype(np.float16), small.astype(np.float16), skeleton_length_mm(geo, DEFAULT_CANVAS.size_mm)


def synth_train_rows(synth_root: str | Path) -> list[tuple[str, str, str]]:
    """(sample_id, path, character) of every log of the root's ``train`` split, checked:
    ``splits.json`` must exist, and no id may also be in ``collected``, ``val`` or ``test``."""
    from callibench.data.dataset import SPLITS_NAME, load_index, load_splits

    root = Path(synth_root)
    if not (root / SPLITS_NAME).is_file():
        raise FileNotFoundError(f"{root / SPLITS_NAME}: missing; the unlabeled set reads the train split from it "
                                f"(build the tables with `callibench data index {root}`)")
    splits = load_splits(root)["splits"]
    train = set(splits.get("train", []))
    if not train:
        raise ValueError(f"{root / SPLITS_NAME}: split 'train' is empty or missing")
    for s in _FORBIDDEN_SPLITS:
        both = train & set(splits.get(s, []))
        if both:
            raise ValueError(f"{root / SPLITS_NAME}: {len(both)} ids are in both 'train' and {s!r} (e.g. {sorted(both)[0]}); fix the splits")
    idx = load_index(root)
    rows = idx[idx["sample_id"].isin(train)].sort_values("sample_id")
    return [(r.sample_id, r.path, r.character) for r in rows.itertuples()]


def build_unlabeled_set(n_font: int, *, synth_root: str | Path | None, image_px: int, seed: int = 0, cache: str | Path,
                        data: str | Path | None = None, progress: bool = True,
                        sources: Sequence[str] = FONT_SOURCES) -> UnlabeledSet:
    """The unlabeled set (module docstring): ``n_font`` font renders + the train scans of ``synth_root``.

    Cached as ``<cache>/unlabeled-<key>.npz`` (key = hash of every setting, the test
    character list and the synth root's train ids); chunks under ``<cache>/unlabeled-<key>.parts/``
    make a killed build resumable.
    """
    from callibench.data.fontdata import apply_appearance, test_characters

    order = font_character_order(seed, data)
    test = test_characters(data)
    check_no_test_leak(order, data)  # also raises when no test set is built
    synth = synth_train_rows(synth_root) if synth_root is not None else []
    check_no_test_leak([c for _, _, c in synth], data, where=f"train split of {synth_root}")
    settings = {"version": UNLABELED_VERSION, "n_font": n_font, "px": image_px, "seed": seed, "sources": list(sources),
                "test_hash": hashlib.sha256("".join(sorted(test)).encode()).hexdigest()[:16],
                "synth_root": str(synth_root) if synth_root else None,
                "synth_ids_hash": hashlib.sha256("".join(s for s, _, _ in synth).encode()).hexdigest()[:16], "chunk": CHUNK}
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]
    cache = Path(cache)
    final = cache / f"unlabeled-{key}.npz"
    if final.is_file():
        return UnlabeledSet.load(final)
    parts_dir = cache / f"unlabeled-{key}.parts"
    parts_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()

    # Image i comes from source i % len(sources); each source walks the order on its own.
    # Chunks store every source's walk position, so a resumed build continues exactly.
    renderers = [_Renderer(s, data) for s in sources]
    pos = [0] * len(renderers)
    skipped: dict[str, dict[str, int]] = {s: {} for s in sources}
    parts: list[UnlabeledSet] = []
    n_chunks = (n_font + CHUNK - 1) // CHUNK
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_font + len(synth), desc="unlabeled images", unit="img")
    for ci in range(n_chunks):
        pf = parts_dir / f"font-{ci:05d}.npz"
        lo, hi = ci * CHUNK, min(n_font, (ci + 1) * CHUNK)
        if pf.is_file():
            p = UnlabeledSet.load(pf)
            pos = p.meta["walk_pos"]
            skipped = p.meta["skipped"]
        else:
            xs, ts, sk, src, ids, chs = [], [], [], [], [], []
            for i in range(lo, hi):
                r = i % len(renderers)
                image = None
                while image is None:
                    if pos[r] >= len(order):
                        raise ValueError(f"font source {sources[r]!r} ran out of non-test characters after "
                                         f"{len(order)}; ask for fewer font images")
                    ch = order[pos[r]]
                    pos[r] += 1
                    image, status = renderers[r].render(ch)
                    if image is None:
                        skipped[sources[r]][status] = skipped[sources[r]].get(status, 0) + 1
                assert ch not in test
                treated = apply_appearance(image, seed=int(seed * 1_000_003 + i))
                x, t, s = _features_row(treated, image_px, geometry256=image)
                xs.append(x)
                ts.append(t)
                sk.append(s)
                src.append(f"font:{sources[r]}" + (" (synthetic)" if sources[r] == "clerical" else ""))
                ids.append(f"{sources[r]}/{ch}")
                chs.append(ch)
            p = UnlabeledSet(np.stack(xs), np.stack(ts), np.asarray(sk), src, ids, chs,
                             meta={"walk_pos": list(pos), "skipped": skipped})
            p.save(pf)
        parts.append(p)
        if bar is not None:
            bar.update(hi - lo)
    if synth:
        from callibench.data.mcap_io import read_sample

        pf = parts_dir / "synth.npz"
        if pf.is_file():
            p = UnlabeledSet.load(pf)
        else:
            xs, ts, sk, src, ids, chs = [], [], [], [], [], []
            name = Path(synth_root).name
            bad = 0
            for sid, rel, ch in synth:
                s = read_sample(Path(synth_root) / rel)
                if s.image is None:
                    bad += 1
                    continue
                img = s.image
                if img.shape != DEFAULT_CANVAS.shape:
                    img = resize_area(img, DEFAULT_CANVAS.px)
                x, t, k = _features_row(img, image_px)
                xs.append(x)
                ts.append(t)
                sk.append(k)
                src.append(f"synth:{name} (synthetic)")
                ids.append(sid)
                chs.append(ch)
                if bar is not None:
                    bar.update(1)
            p = UnlabeledSet(np.stack(xs), np.stack(ts), np.asarray(sk), src, ids, chs, meta={"no_scan": bad})
            p.save(pf)
        parts.append(p)
    if bar is not None:
        bar.close()
    out_meta = dict(settings, skipped=skipped, n=sum(len(p) for p in parts), n_font_images=n_font,
                    n_synth_scans=len(parts[-1]) if synth else 0,
                    synthetic_parts=["font:clerical", "synth:*"],
                    test_chars_checked=len(test), build_s=round(time.time() - t0, 1),
                    excluded_splits=list(_FORBIDDEN_SPLITS) if synth else [])
    out = UnlabeledSet.concat(parts, out_meta, image_px)
    check_no_test_leak(out.chars, data)
    out.save(final)
    return out
