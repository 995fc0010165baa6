"""Two datasets of one object side by side: settle rate, severity, area ratio, face-down, per vertex.

    jaxtouch simulate --object cloth --n 64 --seed 0 --backend mjx --out /tmp/cloth_mjx.npz
    jaxtouch simulate --object cloth --n 64 --seed 0 --backend c --out /tmp/cloth_c.npz
    python experiments/backend_agreement.py /tmp/cloth_mjx.npz /tmp/cloth_c.npz --figure agreement.png

The question is whether the two files come from one distribution (a chaotic cloth settles in a
different fold on each engine; what they must share is how often and how). The work is
`jaxtouch.sim.agreement`; --out also writes the result as JSON, --figure the histograms and the
per-vertex mean-height maps side by side. Exit 1 when --min-settle-ratio is given and the first
file's settle rate is below that fraction of the second's.
"""

import argparse
import json
import sys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", help="dataset .npz (e.g. made by MJX-warp)")
    p.add_argument("b", help="dataset .npz of the same object (e.g. made by C MuJoCo on the same seed)")
    p.add_argument("--labels", default=None, help="comma-separated names of a and b (default: their backends)")
    p.add_argument("--figure", default=None, help="also draw the comparison into this .png")
    p.add_argument("--out", default=None, help="also write the result as JSON here")
    p.add_argument("--min-settle-ratio", type=float, default=None,
                   help="fail (exit 1) when a's settle rate is below this fraction of b's (e.g. 0.9)")
    args = p.parse_args(argv)

    from jaxtouch.core import data
    from jaxtouch.core.errors import JaxtouchError
    from jaxtouch.sim.agreement import backend_agreement, format_agreement, save_agreement_figure

    try:
        labels = None
        if args.labels is not None:
            labels = tuple(args.labels.split(","))
            if len(labels) != 2 or not all(labels):
                raise JaxtouchError(f"--labels must name two datasets, got {args.labels!r}")
        a, b = data.load_dataset(args.a), data.load_dataset(args.b)
        result = backend_agreement(a, b)
        if args.figure:
            save_agreement_figure(a, b, args.figure, result, labels)
    except JaxtouchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_agreement(result))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    if args.min_settle_ratio is not None and result["settle"]["ratio"] < args.min_settle_ratio:
        print(f"settle ratio {result['settle']['ratio']:.3f} is below {args.min_settle_ratio}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
