#!/usr/bin/env python3
"""Load a .rrd recording with the rerun-sdk Python package (pinned 0.36.3 in
scripts/py-requirements.txt) and print what it holds, as JSON on stdout:

  {"rerun_version": ..., "timelines": [...], "entities": {path: [archetype, ...]},
   "static_entities": [...], "verified": true|null}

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
        "verified": verified,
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
