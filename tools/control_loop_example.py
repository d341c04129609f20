#!/usr/bin/env python
"""The control-loop example under the name the issue tracker gives it.

    python tools/control_loop_example.py --rate 1000             # 1 kHz, markers at 100 Hz
    python tools/control_loop_example.py --rate 100 --seconds 20

The loop itself lives in the package (:mod:`armadapt.examples.control_loop`, also
``python -m armadapt.examples.control_loop``) so that an installed armadapt has it; this
file only runs it. The replanner's worker process is started with "spawn", hence the
``__main__`` guard.
"""

import sys

from armadapt.examples.control_loop import main

if __name__ == "__main__":
    sys.exit(main())
