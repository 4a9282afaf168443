"""MoGDE demo on any image: 3D boxes, bird's-eye view with distances, ground depth, horizon.

    python demo/mono_det_demo.py IMAGE CONFIG [CHECKPOINT] --calib CALIB --out OUT.png

The command line of :func:`mogde_plugin.visualization.demo.main` (``--help`` for the flags).
A bad input stops it with one ``error:`` line naming the file (or config key) and exit status 2.
"""

from __future__ import annotations

import sys

from mogde_plugin.visualization.demo import main

if __name__ == '__main__':
    sys.exit(main())
