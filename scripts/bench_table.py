"""Prints a benchmark results file (one JSON object per line) as a table."""
import json
import platform
import sys

rows = [json.loads(line) for line in open(sys.argv[1]) if line.strip()]
cols = [
    ("particles", "particles", "{:.0e}"), ("ranks", "ranks", "{}"),
    ("ghosts_total", "ghosts", "{}"),
    ("migration_after_small_move_s", "migrate s", "{:.4f}"),
    ("halo_build_s", "halo build s", "{:.4f}"),
    ("halo_refresh_scalar_s", "refresh 1 s", "{:.2e}"),
    ("halo_refresh_vector3_s", "refresh 3 s", "{:.2e}"),
    ("neighbour_search_s", "nbr search s", "{:.3f}"),
    ("cg_time_per_iteration_s", "CG s/it", "{:.4f}"),
    ("cg_unknown_iterations_per_s", "CG unknown-it/s", "{:.3e}"),
]
print(f"# {platform.node()} {platform.processor() or platform.machine()}, python {platform.python_version()}")
print("| " + " | ".join(c[1] for c in cols) + " |")
print("|" + "---|" * len(cols))
for r in rows:
    print("| " + " | ".join(fmt.format(r[k]) for k, _, fmt in cols) + " |")
