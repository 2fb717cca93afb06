"""Per-message cost of the run log's hot path, the options side by side, interleaved.

What one /plant record costs to encode and to add to an MCAP chunk, for the choices
harness/log.py made and the ones it did not: stdlib ``json.dumps`` (with the NaN -> null fix),
a prebuilt ``%r`` format string, ``orjson``; ``mcap.writer.Writer.add_message`` against the
log's own chunk writer; no compression, lz4, zstd (both ship with mcap). Each case runs
``--n`` messages per repeat, cases interleaved, CPU time of this thread; prints the median and
the worst over the repeats, and bytes per message on disk.

    PYTHONPATH=. python bench/bench_log.py [--n 5000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from harness.log import RunLog, _dumps_std, encode  # noqa: E402
from harness.mcap_file import McapFile  # noqa: E402
from harness.topics import PLANT  # noqa: E402


def _plant_msg(rng: np.random.Generator) -> dict:
    """A /plant record with full-precision numbers, as the bridge writes them (lists)."""
    return {"t_s": 1.23, "x": rng.normal(size=11).tolist(), "north_ft": 1234.5678901234,
            "east_ft": 3.25, "surfaces": rng.normal(size=4).tolist(),
            "u_cmd": rng.normal(size=4).tolist(),
            "limits_lower": [0.0, -0.4363323129985824, -0.3752457891787809, -0.5235987755982988],
            "limits_upper": [1.0, 0.4363323129985824, 0.3752457891787809, 0.5235987755982988],
            "wind_ned_fps": [0.0, 0.0, 0.0]}


_FMT = ('{"t_s":%r,"x":[' + ",".join(["%r"] * 11) + '],"north_ft":%r,"east_ft":%r,"surfaces":['
        + ",".join(["%r"] * 4) + '],"u_cmd":[' + ",".join(["%r"] * 4) + '],"limits_lower":['
        + ",".join(["%r"] * 4) + '],"limits_upper":[' + ",".join(["%r"] * 4)
        + '],"wind_ned_fps":[%r,%r,%r]}')


def _fmt_encode(m: dict) -> bytes:
    """Prebuilt format string (no NaN handling: it would need a check on top)."""
    return (_FMT % (m["t_s"], *m["x"], m["north_ft"], m["east_ft"], *m["surfaces"], *m["u_cmd"],
                    *m["limits_lower"], *m["limits_upper"], *m["wind_ned_fps"])).encode()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="messages per case and repeat")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    n = args.n
    rng = np.random.default_rng(0)
    msgs = [_plant_msg(rng) for _ in range(64)]  # a few distinct ones, cycled
    data = encode(msgs[0])
    tmp = Path(tempfile.mkdtemp(prefix="bench_log_"))
    sizes: dict[str, float] = {}

    def enc_case(f):
        def case() -> float:
            t0 = time.thread_time()
            for k in range(n):
                f(msgs[k & 63])
            return time.thread_time() - t0
        return case

    def mcap_writer(comp: CompressionType):
        def case() -> float:
            buf = io.BytesIO()
            w = Writer(buf, chunk_size=128 * 1024, compression=comp)
            w.start()
            cid = w.register_channel(PLANT, "json", w.register_schema("p", "jsonschema", b"{}"))
            t0 = time.thread_time()
            for k in range(n):
                w.add_message(cid, k * 10_000_000, data, k * 10_000_000)
            dt = time.thread_time() - t0
            w.finish()
            sizes[f"mcap.Writer.add_message {comp.name.lower()}"] = buf.tell() / n
            return dt
        return case

    def own_writer(comp: str):
        def case() -> float:
            path = tmp / f"own_{comp or 'none'}.mcap"
            f = McapFile(path, comp)
            cid = f.add_channel(PLANT, "json", 0)
            t0 = time.thread_time()
            for k in range(n):
                f.add_message(cid, k * 10_000_000, data)
            dt = time.thread_time() - t0
            f.finish()
            sizes[f"McapFile.add_message {comp or 'none'}"] = path.stat().st_size / n
            return dt
        return case

    def runlog(comp: str):
        def case() -> float:
            path = tmp / f"runlog_{comp or 'none'}.mcap"
            log = RunLog(path, {}, {}, compression=comp)
            write = log.write
            t0 = time.thread_time()
            for k in range(n):
                write(PLANT, k * 0.01, msgs[k & 63])
            dt = time.thread_time() - t0
            log.close({"status": "ok"})
            sizes[f"RunLog.write /plant {comp or 'none'}"] = path.stat().st_size / n
            return dt
        return case

    cases = {
        "encode: json.dumps + NaN fix": enc_case(_dumps_std),
        "encode: prebuilt %r format": enc_case(_fmt_encode),
        "encode: orjson (log.encode)": enc_case(encode),
        "mcap.Writer.add_message none": mcap_writer(CompressionType.NONE),
        "mcap.Writer.add_message lz4": mcap_writer(CompressionType.LZ4),
        "mcap.Writer.add_message zstd": mcap_writer(CompressionType.ZSTD),
        "McapFile.add_message none": own_writer(""),
        "McapFile.add_message lz4": own_writer("lz4"),
        "McapFile.add_message zstd": own_writer("zstd"),
        "RunLog.write /plant none": runlog(""),
        "RunLog.write /plant lz4": runlog("lz4"),
        "RunLog.write /plant zstd": runlog("zstd"),
    }
    res: dict[str, list[float]] = {k: [] for k in cases}
    for i in range(args.repeats):
        for k, case in cases.items():
            res[k].append(case() / n * 1e6)
        print(f"  repeat {i + 1}/{args.repeats} done", flush=True)
    print(f"us per /plant message ({len(data)} bytes of JSON), CPU time, {args.repeats} "
          f"repeats x {n} messages, interleaved:")
    for k, v in res.items():
        size = f"   {sizes[k]:6.1f} bytes/msg on disk" if k in sizes else ""
        print(f"  {k:34s} median {statistics.median(v):6.2f}   worst {max(v):6.2f}{size}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
