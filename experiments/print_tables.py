"""Print the paper's tables with our numbers beside them, as markdown, from result files only.

    python experiments/print_tables.py results/quick
"""

import sys

from jaxtouch.experiments import tables
from jaxtouch.experiments.report import read_all


def main(argv):
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    results = read_all(argv[0])
    sections = [
        ("Table I", tables.table1(results["table1"])),
        ("Ablation (cloth)", tables.ablation(results["ablation"])),
        ("Soft body", tables.softbody(results["softbody"])),
        ("Table II (cloth)", tables.table2(results["active_cloth"])),
        ("Active sensing, rope", tables.active(results["active_rope"], "rope")),
        ("Active sensing, soft body", tables.active(results["active_softbody"], "softbody")),
        ("Occlusion, cloth", tables.occlusion(results["occlusion"], "cloth")),
        ("Occlusion, rope", tables.occlusion(results["occlusion"], "rope")),
    ]
    for title, text in sections:
        print(f"## {title}\n\n{text}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
