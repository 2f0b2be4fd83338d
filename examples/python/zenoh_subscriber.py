# Tip position of a live Sprout run from `sprout-gateway --json` (pip install eclipse-zenoh).
import json, sys, zenoh
instance, endpoint = sys.argv[1], sys.argv[2]  # e.g. demo tcp/127.0.0.1:7447
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
with zenoh.open(conf) as session, session.declare_subscriber(f"sprout/{instance}/json/state") as sub:
    print("subscribed", flush=True)
    for sample in sub:
        s = json.loads(sample.payload.to_string())
        print(f"t {s['sim_time']:.3f} s  tip {s['p'][0]:.4f} {s['p'][1]:.4f} {s['p'][2]:.4f} m  {' '.join(s['flag_names'])}", flush=True)
        if "FINAL" in s["flag_names"]: break
