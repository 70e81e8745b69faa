#!/usr/bin/env python3
"""Writes fuzz/seeds/: every file of the replay corpus with its format's byte in front.

    python3 fuzz/seeds.py

The byte is the format's place in `flashmix_host::formats::Format::ALL`; the corpus
folders carry the same names, so a folder this script does not know is an error.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The order of Format::ALL.
FORMATS = ["blob", "scans", "buffer", "checkpoint", "pcd", "ply", "kitti-bin", "poses",
           "config", "refine", "pcap"]


def main():
    corpus = os.path.join(ROOT, "flashmix-host", "tests", "corpus")
    out = os.path.join(ROOT, "fuzz", "seeds")
    os.makedirs(out, exist_ok=True)
    count = 0
    for name in sorted(os.listdir(corpus)):
        folder = os.path.join(corpus, name)
        if not os.path.isdir(folder):
            continue
        if name not in FORMATS:
            sys.exit(f"{folder}: no format named {name} in Format::ALL; update FORMATS here")
        for f in sorted(os.listdir(folder)):
            with open(os.path.join(folder, f), "rb") as src:
                data = src.read()
            with open(os.path.join(out, f"{name}-{f}"), "wb") as dst:
                dst.write(bytes([FORMATS.index(name)]) + data)
            count += 1
    print(f"{count} seeds in {out}")


if __name__ == "__main__":
    main()
