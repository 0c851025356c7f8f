"""Print the shard column table of docs/shards.md from kemp_data.shards.schema (the single source of truth).

`python tools/gen_schema_doc.py` prints the table; tests check that docs/shards.md contains it verbatim.
"""

from __future__ import annotations

from kemp_data.shards.schema import COLUMNS, columns
from kemp_data.vectorize.config import VectorizeConfig


def table() -> str:
    shapes = columns(VectorizeConfig.for_dataset("womd"))
    lines = ["| column | dtype | shape (symbolic) | WOMD default shape | meaning |", "|---|---|---|---|---|"]
    for name, (dtype, shape, desc) in COLUMNS.items():
        sym = "(" + ", ".join(str(s) for s in shape) + (",)" if len(shape) == 1 else ")") if shape else "scalar"
        dflt = str(tuple(shapes[name][1])) if shape else "scalar"
        lines.append(f"| `{name}` | {dtype} | {sym} | {dflt} | {desc} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(table())
