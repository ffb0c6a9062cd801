#!/usr/bin/env python3
"""Republish a recorded bag with its recorded timing, like ``ros2 bag play``.

The command line and its behaviour are :mod:`cndsc_runtime.replay`'s; ``--help`` lists the
options.
"""

import sys

from cndsc_runtime.replay import main

if __name__ == '__main__':
    sys.exit(main())
