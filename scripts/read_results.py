#!/usr/bin/env python3
"""Read a detumble results folder as one table (DuckDB, polars or pyarrow).

    python3 scripts/read_results.py RESULTS [--engine duckdb|polars|pyarrow]
                                    [--expect-rows N] [--compare OTHER_RESULTS]

Every run record is under RESULTS/runs/**/*.parquet (one file per chunk and
shard); manifest.json says what the folder is. Prints the row count, the schema
and the runs per controller and status. --expect-rows checks the row count and
the column types (exit 1 on mismatch); --compare checks that two folders hold
the same rows, all columns but wall_time_s (e.g. a Slurm run against a
single-machine run). A missing module is an error, never a skip.
"""
import argparse
import json
import sys
from pathlib import Path


def glob(root: Path) -> str:
    return str(root / "runs" / "**" / "*.parquet")


def read_duckdb(root: Path):
    import duckdb

    con = duckdb.connect()
    rel = con.sql(f"SELECT * FROM read_parquet('{glob(root)}', hive_partitioning = false)")
    types = {name: str(t) for name, t in zip(rel.columns, rel.types)}
    n = con.sql(f"SELECT count(*) FROM read_parquet('{glob(root)}')").fetchall()[0][0]
    by = con.sql(
        f"SELECT controller, status, count(*) AS runs FROM read_parquet('{glob(root)}') "
        "GROUP BY ALL ORDER BY ALL"
    ).fetchall()
    return n, types, by


def read_polars(root: Path):
    import polars as pl

    df = pl.scan_parquet(glob(root), hive_partitioning=False).collect()
    types = {k: str(v) for k, v in df.schema.items()}
    by = df.group_by(["controller", "status"]).len().sort(["controller", "status"]).rows()
    return df.height, types, by


def read_pyarrow(root: Path):
    import pyarrow.dataset as ds

    t = ds.dataset(str(root / "runs"), format="parquet", partitioning=None).to_table()
    types = {f.name: str(f.type) for f in t.schema}
    by = t.group_by(["controller", "status"]).aggregate([("run_id", "count")]).to_pylist()
    by = sorted((r["controller"], r["status"], r["run_id_count"]) for r in by)
    return t.num_rows, types, by


def canonical(root: Path):
    import pyarrow.dataset as ds

    t = ds.dataset(str(root / "runs"), format="parquet", partitioning=None).to_table()
    t = t.drop_columns(["wall_time_s"]).sort_by("run_id")
    return t


def check_types(types: dict, engine: str) -> list:
    manifest_errors = []
    ints = {"duckdb": ("UBIGINT", "UINTEGER", "BIGINT"), "polars": ("UInt64", "UInt32", "Int64"), "pyarrow": ("uint64", "uint32", "int64")}[engine]
    floats = {"duckdb": ("DOUBLE",), "polars": ("Float64",), "pyarrow": ("double",)}[engine]
    strings = {"duckdb": ("VARCHAR",), "polars": ("String", "Utf8"), "pyarrow": ("string",)}[engine]
    want = {"run_id": ints, "scenario_id": ints, "seed": ints, "controller": strings, "status": strings,
            "fail_time_s": floats, "fail_reason": strings, "wall_time_s": floats}
    for col, ok in want.items():
        if types.get(col) not in ok:
            manifest_errors.append(f"{engine}: column {col} has type {types.get(col)}, expected one of {ok}")
    return manifest_errors


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path)
    ap.add_argument("--engine", choices=["duckdb", "polars", "pyarrow"], default="duckdb")
    ap.add_argument("--expect-rows", type=int)
    ap.add_argument("--compare", type=Path)
    a = ap.parse_args()
    manifest = json.loads((a.results / "manifest.json").read_text())
    if a.compare:
        x, y = canonical(a.results), canonical(a.compare)
        if x.schema != y.schema:
            print(f"schemas differ:\n{x.schema}\n---\n{y.schema}", file=sys.stderr)
            return 1
        if not x.equals(y):
            print(f"rows differ: {x.num_rows} vs {y.num_rows} rows", file=sys.stderr)
            return 1
        print(f"same {x.num_rows} rows (all columns but wall_time_s)")
        return 0
    n, types, by = {"duckdb": read_duckdb, "polars": read_polars, "pyarrow": read_pyarrow}[a.engine](a.results)
    print(f"{a.engine}: {n} rows of study {manifest['study_name']!r} (manifest: {manifest['runs_written']} of {manifest['n_runs']} written)")
    for k, v in types.items():
        print(f"  {k}: {v}")
    for row in by:
        print("  ", *row)
    errors = []
    if a.expect_rows is not None:
        if n != a.expect_rows:
            errors.append(f"{a.engine}: {n} rows, expected {a.expect_rows}")
        errors += check_types(types, a.engine)
        for f in manifest["factors"]:
            if f["column"] not in types:
                errors.append(f"{a.engine}: factor column {f['column']} missing")
        for m in manifest["metrics"]:
            if types.get(m) not in {"duckdb": ("DOUBLE",), "polars": ("Float64",), "pyarrow": ("double",)}[a.engine]:
                errors.append(f"{a.engine}: metric column {m} has type {types.get(m)}")
    for e in errors:
        print(e, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
