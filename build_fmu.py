"""Build dist/ConeFMU.fmu and dist/DropBody.fmu (see conefmu/build.py):
python build_fmu.py [--n-max N] [--dest DIR]"""

import argparse

from conefmu.build import build_all

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n-max", type=int, default=20, help="number of b[n] outputs (N_max)")
    parser.add_argument("--dest", default="dist", help="output folder")
    args = parser.parse_args()
    for path in build_all(args.dest, args.n_max):
        print(path)
