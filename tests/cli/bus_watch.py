"""Count samples per key on a router, printing the counts as JSON lines (a test helper).

Run as a script (in another network namespace, through ``ip netns exec``) by
``tests/cli/test_deploy.py``: ``bus_watch.py ENDPOINT ZENOH_CONFIG KEY...``. Prints
``{"ready": true}`` once subscribed, then ``{KEY: count, ...}`` whenever a count changes.
A plain zenoh session: not Kobo's code, as an outside client would be.
"""

from __future__ import annotations

import json
import sys
import threading

import json5
import zenoh


def main() -> None:
    endpoint, config_path, *keys = sys.argv[1:]
    with open(config_path, encoding="utf-8") as f:
        tree = json5.load(f)
    tree["connect"] = {"endpoints": [endpoint]}
    tree.setdefault("scouting", {})["multicast"] = {"enabled": False}
    counts = dict.fromkeys(keys, 0)
    lock = threading.Lock()

    def counter(key: str) -> object:
        def on_sample(_sample: zenoh.Sample) -> None:
            with lock:
                counts[key] += 1

        return on_sample

    session = zenoh.open(zenoh.Config.from_json5(json.dumps(tree)))
    try:
        subscribers = [session.declare_subscriber(k, counter(k)) for k in keys]
        print(json.dumps({"ready": True}), flush=True)
        last: dict[str, int] = {}
        while sys.stdin.readline():  # one line from the test: print the counts now
            with lock:
                last = dict(counts)
            print(json.dumps(last), flush=True)
        for subscriber in subscribers:
            subscriber.undeclare()
    finally:
        session.close()


if __name__ == "__main__":
    main()
