"""Compare two capture folders (before/run.sh outputs): episodes.jsonl rows apart from
provenance and timing fields, episode logs' arrays, the first shard's hash, the eval JSON."""
import hashlib, json, sys
from pathlib import Path
import numpy as np

a, b = Path(sys.argv[1]), Path(sys.argv[2])
TIMING = lambda k: k == "wall_s" or k.startswith("time_") or k == "provenance" or k == "seconds"

def rows(p):
    out = {}
    for line in p.read_text().splitlines():
        r = json.loads(line)
        out[r["key"]] = {k: v for k, v in r.items() if not TIMING(k)}
    return out

bad = 0
for run in ("run-a", "run-b"):
    ra, rb = rows(a / run / "episodes.jsonl"), rows(b / run / "episodes.jsonl")
    print(run, len(ra), "rows before,", len(rb), "after")
    if ra.keys() != rb.keys():
        print("  key sets differ", set(ra) ^ set(rb)); bad += 1
    for k in sorted(set(ra) & set(rb)):
        if ra[k] != rb[k]:
            diff = {f: (ra[k].get(f), rb[k].get(f)) for f in set(ra[k]) | set(rb[k]) if ra[k].get(f) != rb[k].get(f)}
            print("  DIFF", k, diff); bad += 1
    logs_a = sorted((a / run / "logs").glob("*.npz"))
    nlog = 0
    for la in logs_a:
        lb = b / run / "logs" / la.name
        if not lb.exists():
            print("  missing log", la.name); bad += 1; continue
        za, zb = np.load(la, allow_pickle=False), np.load(lb, allow_pickle=False)
        keys = [k for k in za.files if "time" not in k and "wall" not in k]
        for k in keys:
            if k not in zb.files or za[k].shape != zb[k].shape or not np.array_equal(za[k], zb[k], equal_nan=True):
                print("  LOG DIFF", la.name, k); bad += 1
        nlog += 1
    print(f"  {nlog} logs compared (timing arrays skipped)")
h = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()
for sh in sorted((a / "data-first" / "shards").glob("*.npz")):
    same = h(sh) == h(b / "data-first" / "shards" / sh.name)
    print("shard", sh.name, h(sh)[:16], "identical" if same else "DIFFERENT"); bad += not same
ea, eb = (json.loads((x / "eval-pioformer.json").read_text()) for x in (a, b))
ea.pop("seconds", None); eb.pop("seconds", None)
for k in ("data", "checkpoint"):  # paths of the two code trees
    ea.pop(k, None); eb.pop(k, None)
print("eval JSON", "identical (apart from seconds and the data and checkpoint paths)" if ea == eb else "DIFFERENT"); bad += ea != eb
print("RESULT:", "IDENTICAL" if not bad else f"{bad} differences")
sys.exit(bool(bad))
