"""Where the cycles of the avalanche kernel go: a sampled profile by instruction.

Run on demand (not part of the tests; needs Linux ``perf`` and ``objdump``)::

    python benchmarks/profile_kernel.py [--avalanches 300] [--top 25] [--asm OUT.txt]

``count_move.py`` counts instructions, which do not say where a cycle waits
(a cache miss, a mispredicted branch, a long chain of dependent
operations). This script samples the program counter with ``perf record -e
cpu-clock`` (a timer, so it works where the processor's counters are not
available, as in this virtual machine) while a child process runs the Fig. 4
scene (N = 4000, Lx = 50, Ly = 200, R = 1, delta = 0.1, eps = 1e-6, seed 1):
the pile, 200 avalanches of transient and ``--avalanches`` more (the
kernels are compiled, or loaded from the cache, by a run before). Numba's
code has no symbols for ``perf``, so the child copies every anonymous
executable mapping of its memory (the compiled kernels) into files before
it exits; the samples are matched to those copies and the one holding most
of them (the avalanche loop, into which the move is inlined) is
disassembled with ``objdump``.

Prints the share of all samples in that code, then its hottest windows of
16 instructions (address range, share, cumulative share) and the hottest
single instructions. A sample lands on the instruction after the one that
waited, often on the one after a load that missed. Which part of the
kernel a window is has to be read off its instructions (the list scan,
for example, is the loop of a 32-bit index load, two dependent coordinate
loads and four stores into the buffer). ``--asm`` writes the whole
annotated disassembly (samples, address, instruction) to a file.
"""

import argparse
import collections
import ctypes
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENE = dict(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=1)


def child(folder, avalanches):
    """Run the scene, then copy the anonymous executable mappings to ``folder``."""
    from mpigran import Bin

    b = Bin(**SCENE).deposit_pile()
    b.run(200)
    t = time.perf_counter()
    out = b.run(avalanches)
    dt = time.perf_counter() - t
    print(f"child: {out.moves.sum()} moves, {dt * 1e9 / out.moves.sum():.0f} ns a move")
    for line in Path("/proc/self/maps").read_text().splitlines():
        parts = line.split()
        if "x" in parts[1] and len(parts) < 6:  # executable and backed by no file
            lo, hi = (int(v, 16) for v in parts[0].split("-"))
            (Path(folder) / f"code_{lo:x}.bin").write_bytes(ctypes.string_at(lo, hi - lo))


def disassemble(path, lo):
    """``[(address, text)]`` of the code copied to ``path``, loaded at ``lo``."""
    r = subprocess.run(["objdump", "-D", "-b", "binary", "-mi386:x86-64",
                        f"--adjust-vma={lo:#x}", str(path)], capture_output=True, text=True,
                       check=True)
    out = []
    for line in r.stdout.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\t[0-9a-f ]+\t(.*)", line)
        if m:
            out.append((int(m.group(1), 16), m.group(2).strip()))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--avalanches", type=int, default=300, help="avalanches sampled")
    p.add_argument("--top", type=int, default=25, help="hottest windows printed")
    p.add_argument("--asm", help="write the annotated disassembly here")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args.child, args.avalanches)
        return
    for tool in ("perf", "objdump"):
        if shutil.which(tool) is None:
            raise SystemExit(f"profile_kernel: no {tool} on the PATH")
    # compile (or load) the kernels first, so that the samples are of the run
    warm = ("from mpigran import Bin; Bin(N=300, Lx=15.0, R=1.0, seed=1)"
            ".deposit_pile().run(2)")
    subprocess.run([sys.executable, "-c", warm], check=True)
    with tempfile.TemporaryDirectory(prefix="profile_kernel.") as tmp:
        data = Path(tmp) / "perf.data"
        cmd = ["perf", "record", "-q", "-e", "cpu-clock", "-F", "4000", "-o", str(data),
               sys.executable, str(Path(__file__).resolve()), "--child", tmp,
               "--avalanches", str(args.avalanches)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"profile_kernel: perf record failed:\n{r.stderr[-2000:]}")
        print(r.stdout.strip())
        r = subprocess.run(["perf", "script", "-i", str(data), "-F", "ip"],
                           capture_output=True, text=True)
        ips = collections.Counter(int(v, 16) for v in r.stdout.split())
        total = sum(ips.values())
        maps = []
        for f in Path(tmp).glob("code_*.bin"):
            lo = int(f.stem[5:], 16)
            hi = lo + f.stat().st_size
            maps.append((sum(c for a, c in ips.items() if lo <= a < hi), lo, f))
        if not maps or total == 0:
            raise SystemExit("profile_kernel: no samples in compiled code")
        hits, lo, path = max(maps)
        code = disassemble(path, lo)
    print(f"{total} samples, {hits} ({100 * hits / total:.1f} %) in the compiled kernel "
          f"at {lo:#x}")
    windows = []
    for i in range(0, len(code), 16):
        w = code[i:i + 16]
        windows.append((sum(ips.get(a, 0) for a, _ in w), w[0][0], w[-1][0]))
    windows.sort(reverse=True)
    acc = 0
    print("hottest windows of 16 instructions (offsets from the start of the code):")
    for c, a, b in windows[:args.top]:
        acc += c
        print(f"  {a - lo:#07x}-{b - lo:#07x}  {100 * c / hits:5.1f} %  cumulative "
              f"{100 * acc / hits:5.1f} %")
    print("hottest instructions:")
    for c, a, t in sorted(((ips.get(a, 0), a, t) for a, t in code), reverse=True)[:args.top]:
        print(f"  {a - lo:#07x}  {100 * c / hits:5.1f} %  {t}")
    if args.asm:
        with open(args.asm, "w") as f:
            for a, t in code:
                f.write(f"{ips.get(a, 0):6d}  {a - lo:#07x}  {t}\n")


if __name__ == "__main__":
    main()
