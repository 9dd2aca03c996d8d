"""Meshing speed against error: the same as `sdfmesh bench` (see sdfmesh/bench.py).

    python benchmarks/bench_mesh.py                 # the README's sweep
    python benchmarks/bench_mesh.py --quick         # two small resolutions
    python benchmarks/bench_mesh.py --scenes menger3 --resolutions 512 --repeat 1
"""

import sys

from sdfmesh.bench import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
