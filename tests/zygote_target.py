"""A tiny ``python -m`` target for tests/test_zygote.py: one behaviour per first argument.

``exit N``       exit with status N (``sys.exit``)
``raise``        an uncaught exception
``lines N``      print N numbered lines, one every few ms, then wait for stdin to close
``ready``        print "ready", then sleep until signalled (SIGINT: KeyboardInterrupt)
``warn``         a UserWarning and a logged warning (to stderr, as a fresh interpreter shows them)
``where``        print the working directory, RDA_ZYGOTE_PROBE and the process group as JSON
``modules M...`` print, as JSON, which of the modules M are imported already
``spawn``        (a parent) start a zygote and a ``ready`` node from it, print both pids,
                 then sleep until killed
"""

from __future__ import annotations

import json
import os
import sys
import time


def main(argv: list[str]) -> int:
    what = argv[0]
    if what == "exit":
        sys.exit(int(argv[1]))
    if what == "raise":
        raise RuntimeError("zygote_target: uncaught on purpose")
    if what == "lines":
        for i in range(int(argv[1])):
            print(f"line {i}")
            time.sleep(0.002)
        sys.stdin.read()
        return 0
    if what == "ready":
        print("ready", flush=True)
        while True:
            time.sleep(1.0)
    if what == "warn":
        import logging
        import warnings

        warnings.warn("zygote_target: a warning", UserWarning, stacklevel=1)
        logging.getLogger("can").warning("zygote_target: a logged warning")
        return 0
    if what == "where":
        print(json.dumps({
            "cwd": os.getcwd(), "probe": os.environ.get("RDA_ZYGOTE_PROBE"),
            "pid": os.getpid(), "pgid": os.getpgid(0), "argv": sys.argv,
        }))  # fmt: skip
        return 0
    if what == "modules":
        print(json.dumps({name: name in sys.modules for name in argv[1:]}))
        return 0
    if what == "spawn":
        from rda.zygote import Zygote

        zygote = Zygote.start(["tests.zygote_target"])
        assert zygote is not None, "no zygote"
        r, w = os.pipe()
        node = zygote.spawn([sys.executable, "-m", "tests.zygote_target", "ready"], stdout=w)
        os.close(w)
        with os.fdopen(r, "rb") as out:
            assert out.readline() == b"ready\n"
        print(json.dumps({"zygote": zygote.pid, "node": node.pid}), flush=True)
        while True:
            time.sleep(1.0)
    raise SystemExit(f"zygote_target: unknown {what!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
