#!/usr/bin/env python3
"""Load a .rrd recording with the rerun-sdk Python package (pinned 0.36.3 in
scripts/py-requirements.txt) and print what it holds, as JSON on stdout:

  {"rerun_version": ..., "timelines": [...], "entities": {path: [archetype, ...]},
   "static_entities": [...], "labelled_points": [path, ...], "verified": true|null,
   "eval_sums": {path: sum over frames},
   "blueprints": [{"entities": {path: [archetype, ...]},
                   "views": [{"path", "class", "name", "origin"}]}]}

"labelled_points" lists the entities whose Points3D carry labels (text on points); "blueprints"
the blueprint stores the file holds (a default layout) and the views they name.

Usage: check_rrd.py FILE.rrd [--verify] [--expect-entity PATH ...] [--expect-timeline NAME ...]

--verify also runs `rerun rrd verify FILE` (the CLI shipped with the wheel, analytics off in a
scratch config dir). Every --expect-* that is missing is reported on stderr and gives exit 1;
a file that does not load gives exit 2.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile


def first_value(batch, suffix):
    """The first non-null value of the column whose name ends with `suffix`, as Python."""
    for name in batch.schema.names:
        if name.endswith(suffix):
            for v in batch.column(name).to_pylist():
                while isinstance(v, list) and v:
                    v = v[0]
                if v not in (None, []):
                    return v
    return None


def blueprint_summary(reader, entry):
    """Entities and views of one blueprint store."""
    store = reader.store(store=entry)
    entities: dict = {}
    for col in store.schema().component_columns():
        arch = (col.archetype or "").rsplit(".", 1)[-1]
        entities.setdefault(col.entity_path, set()).add(arch)
    views = {}
    for chunk in store.stream().to_chunks():
        path = chunk.entity_path
        if not path.startswith("/view/") or path.count("/") != 2:
            continue
        batch = chunk.to_record_batch()
        v = views.setdefault(path, {"path": path})
        for key, suffix in [("class", "class_identifier"), ("name", "display_name"), ("origin", "space_origin")]:
            val = first_value(batch, suffix)
            if val is not None:
                v[key] = val
    return {
        "entities": {k: sorted(x) for k, x in sorted(entities.items())},
        "views": [views[k] for k in sorted(views)],
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("rrd")
    ap.add_argument("--verify", action="store_true")
    ap.add_argument("--expect-entity", action="append", default=[])
    ap.add_argument("--expect-timeline", action="append", default=[])
    a = ap.parse_args()

    import rerun
    from rerun.experimental import RrdReader

    try:
        schema = RrdReader(a.rrd).store().schema()
    except Exception as e:  # noqa: BLE001 - report any load failure
        print(f"{a.rrd}: cannot load: {e}", file=sys.stderr)
        return 2
    entities: dict = {}
    static = set()
    for col in schema.component_columns():
        arch = (col.archetype or "").rsplit(".", 1)[-1]
        entities.setdefault(col.entity_path, set()).add(arch)
        if col.is_static:
            static.add(col.entity_path)
    timelines = sorted(c.name for c in schema.index_columns())
    # Points3D entities with a Labels component (columns are per entity and component).
    labelled_points = sorted(
        {
            col.entity_path
            for col in schema.component_columns()
            if (col.archetype or "").endswith("Points3D") and "labels" in (col.component or "").lower()
        }
    )
    blueprints = [blueprint_summary(RrdReader(a.rrd), bp) for bp in RrdReader(a.rrd).blueprints()]
    # The per-frame evaluation counts, summed (they must add up to ratrack-eval's).
    eval_sums: dict = {}
    for chunk in RrdReader(a.rrd).store().stream().to_chunks():
        if chunk.entity_path.startswith("/metrics/eval/"):
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith("scalars"):
                    vals = [x for row in batch.column(name).to_pylist() for x in (row or [])]
                    eval_sums[chunk.entity_path] = eval_sums.get(chunk.entity_path, 0) + sum(vals)
    verified = None
    if a.verify:
        exe = os.path.join(os.path.dirname(sys.executable), "rerun")
        with tempfile.TemporaryDirectory() as cfg:
            env = dict(os.environ, XDG_CONFIG_HOME=cfg)
            subprocess.run([exe, "analytics", "disable"], env=env, capture_output=True)
            r = subprocess.run([exe, "rrd", "verify", a.rrd], env=env, capture_output=True, text=True)
        verified = r.returncode == 0
        if not verified:
            print(f"{a.rrd}: rerun rrd verify failed: {r.stdout}{r.stderr}", file=sys.stderr)
    out = {
        "rerun_version": rerun.__version__,
        "timelines": timelines,
        "entities": {k: sorted(v) for k, v in sorted(entities.items())},
        "static_entities": sorted(static),
        "labelled_points": labelled_points,
        "verified": verified,
        "blueprints": blueprints,
        "eval_sums": eval_sums,
    }
    print(json.dumps(out, indent=1, sort_keys=True))
    missing = [e for e in a.expect_entity if e not in entities]
    missing += [f"timeline {t}" for t in a.expect_timeline if t not in timelines]
    for m in missing:
        print(f"{a.rrd}: missing {m}", file=sys.stderr)
    if verified is False or missing:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
