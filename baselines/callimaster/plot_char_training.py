"""Training curves of f_theta's stages (MAE, IV, V) from their committed checkpoints' ``train_rows``.

    python -m callibench.baselines.callimaster.plot_char_training [--config small] [--out results/char_training.png]

One panel per stage: the per-epoch mean of the training loss (and Stage IV's held-out validation
loss, Stage V's terms L_img and the priors). Writes the PNG and a markdown table of the first and last rows.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _rows(folder: Path) -> list[dict]:
    f = folder / "config.json"
    return json.loads(f.read_text("utf-8")).get("train_rows", []) if f.is_file() else []


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="small")
    ap.add_argument("--weights", default=str(HERE / "weights"))
    ap.add_argument("--out", default=str(HERE / "results" / "char_training.png"))
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from callibench.atomic import atomic_write_text

    stages = [("MAE", "char-mae", ["train_loss", "train_mse_I", "train_mse_S", "train_mse_D"]),
              ("Stage IV (L_sup, eq. 10)", "char-stage4", ["train_loss", "val_loss", "train_xyz", "train_rho"]),
              ("Stage V (L_real, eq. 11)", "char-stage5", ["train_loss", "train_img", "train_z", "train_len", "train_vel"])]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    lines = ["| stage | term | first epoch | last epoch | epochs | steps |", "|---|---|---|---|---|---|"]
    for ax, (title, name, keys) in zip(axes, stages):
        rows = _rows(Path(args.weights) / f"{name}-{args.config}")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("step")
        for k in keys:
            pts = [(r["step"], r[k]) for r in rows if k in r]
            if pts:
                ax.plot(*zip(*pts), marker="o", ms=3, label=k)
                lines.append(f"| {name} | {k} | {pts[0][1]:.4g} | {pts[-1][1]:.4g} | {len(pts)} | {pts[-1][0]} |")
        if rows:
            ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(out)
    atomic_write_text(out.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
