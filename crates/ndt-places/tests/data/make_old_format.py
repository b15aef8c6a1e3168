"""Cuts `eval_sets_old_format.json` out of an `evaluation.json` written by ndt-data at b31b1cc
(before ndt-places existed): the first two runs, three database places and two queries each (true-neighbour lists cut to four entries, indices as in the full file).

    python3 make_old_format.py /tmp/demo_out/prepared/evaluation.json > eval_sets_old_format.json

The input was the synthetic demo's prepared directory (`cargo xtask demo --out /tmp/demo_out`).
Keys and number formatting are kept as that build wrote them (compact JSON, shortest floats).
"""
import json
import sys

doc = json.load(open(sys.argv[1]))
d = doc["data"]
runs = 2
out = {
    "run_names": d["run_names"][:runs],
    "databases": [db[:3] for db in d["databases"][:runs]],
    "queries": [],
}
for q_run in d["queries"][:runs]:
    qs = []
    for q in q_run[:2]:
        tn = {k: v[:4] for k, v in q["true_neighbours"].items() if int(k) < runs}
        qs.append({"place": q["place"], "true_neighbours": tn})
    out["queries"].append(qs)
doc["data"] = out
sys.stdout.write(json.dumps(doc, separators=(",", ":")))
