"""`hil link check URL [--json] [--rig FILE]`: connect, read status and feedback once, print
them. The first thing a bench engineer runs against a new PLC; it writes nothing to the device.
Exit 0 when the device answered and reports no fault, 1 when it answered with the fault bit set,
2 when it could not be reached or answered with an error (the message says which).

`hil link probe URL [--move [--yes]] [--out FILE]`: which tables and addresses answer, what they
decode to, which map fits (plc_interface/probe.py); writes nothing unless --move is confirmed.

`hil link watch URL [--rate HZ] [--duration S]`: live feedback and the read rate achieved
(read-only).
"""

from __future__ import annotations

import json
import math

from hil.rig import load_rig
from plc_interface.link import LinkError, Status, open_link


def register(sub) -> None:
    p = sub.add_parser("link", help="talk to a PLC, drives or the FMU through a link URL")
    ls = p.add_subparsers(dest="link_command", metavar="ACTION", required=True)
    c = ls.add_parser("check", help="connect, read status and feedback once, print them (writes nothing)")
    c.add_argument("url", metavar="URL", help="fmu:, modbus-tcp://host:port?unit=1, modbus-rtu:///dev/ttyX?baud=19200, canopen://..., opcua://host:4840")
    c.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    c.add_argument("--rig", metavar="FILE", help="rig file (register map, unit id, timeout)")
    c.set_defaults(func=_check)
    pr = ls.add_parser("probe", help="find which registers answer and which register map fits (writes nothing "
                       "unless --move)")
    pr.add_argument("url", metavar="URL", help="modbus-tcp://host:port?unit=1 or modbus-rtu:///dev/ttyX?baud=...")
    pr.add_argument("--rig", metavar="FILE", help="rig file (its map is one candidate; timeout, unit id, scaling)")
    pr.add_argument("--max", type=int, default=200, metavar="N", help="scan addresses 0..N-1 of each table (default 200)")
    pr.add_argument("--move", action="store_true", help="also run the drives at a small setpoint to see which "
                    "registers follow (asks to confirm)")
    pr.add_argument("--move-pct", type=float, default=10.0, metavar="PCT", help="setpoint for --move, %% of full "
                    "scale (default 10)")
    pr.add_argument("--yes", action="store_true", help="do not ask before --move")
    pr.add_argument("--out", metavar="FILE", help="write the suggested rig fragment here")
    pr.add_argument("--json", action="store_true", help="print one JSON object")
    pr.set_defaults(func=_probe)
    w = ls.add_parser("watch", help="show live feedback and the read rate achieved (writes nothing)")
    w.add_argument("url", metavar="URL")
    w.add_argument("--rig", metavar="FILE", help="rig file (register map, unit id, timeout)")
    w.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="reads per second asked for (default 10)")
    w.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    w.set_defaults(func=_watch)
    cc = ls.add_parser("canopen-check", help="check a CAN interface and the two CiA 402 drives on it (read-only)")
    cc.add_argument("url", metavar="URL", help="canopen://socketcan/can0?bitrate=500000&hoist_node=1&crowd_node=2")
    cc.add_argument("--rig", metavar="FILE", help="rig file (timeout)")
    cc.add_argument("--listen", type=float, default=1.5, metavar="S", help="listen this long for the drives' "
                    "heartbeats (default 1.5)")
    cc.set_defaults(func=_canopen_check)


def status_names(word: int) -> list[str]:
    return Status.names(word)


def fault_name(code: int) -> str:
    from plc_interface.plc_logic import FaultCode

    try:
        return FaultCode(code).name.lower()
    except ValueError:
        return "device-specific"


def _json_number(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _check(args) -> int:
    rig = load_rig(args.rig)
    link = open_link(args.url, rig)
    link.open()  # no context manager: a check must not send stop to a PLC that is running
    try:
        fb = link.read()
        rtt_s = link.last_read_rtt_s
    finally:
        link.close()
    report = {
        "url": args.url,
        "link": link.scheme,
        "status_word": fb.status_word,
        "status": status_names(fb.status_word),
        "fault_code": fb.fault_code,
        "fault": fault_name(fb.fault_code) if fb.fault_code else "none",
        "heartbeat_echo": fb.heartbeat_echo,
        "cycle_counter": fb.cycle_counter,
        "hoist_speed_rpm": fb.hoist_speed_rpm,
        "crowd_speed_rpm": fb.crowd_speed_rpm,
        "hoist_force_N": fb.hoist_force_N,
        "crowd_force_N": fb.crowd_force_N,
        "extra": fb.extra,
        "read_rtt_ms": rtt_s * 1e3,
        "notices": list(link.notices),
    }
    if args.json:
        # A register that holds no number yet (0xFFFF 0xFFFF is a float32 NaN) is null in JSON.
        report = {k: _json_number(v) for k, v in report.items()}
        report["extra"] = {k: _json_number(v) for k, v in fb.extra.items()}
        print(json.dumps(report, indent=2, allow_nan=False, default=float))
    else:
        print(f"{args.url}: answered in {rtt_s * 1e3:.2f} ms")
        for notice in link.notices:
            print(f"  note: {notice}")
        print(f"  status word   0x{fb.status_word:04x}  ({', '.join(report['status']) or 'no bits set'})")
        print(f"  fault code    {fb.fault_code} ({report['fault']})")
        print(f"  heartbeat echo {fb.heartbeat_echo}   PLC cycle counter {fb.cycle_counter}")
        print(f"  hoist  {fb.hoist_speed_rpm:10.2f} rpm  {fb.hoist_force_N:12.1f} N")
        print(f"  crowd  {fb.crowd_speed_rpm:10.2f} rpm  {fb.crowd_force_N:12.1f} N")
        for k, v in sorted(fb.extra.items()):
            print(f"  {k:<16} {v:.6g}")
    return 1 if fb.status_word & Status.FAULT else 0


def _confirm(question: str) -> bool:
    import sys

    if not sys.stdin.isatty():
        return False
    return input(f"{question} [y/N] ").strip().lower() in ("y", "yes")


def _probe(args) -> int:
    from plc_interface.probe import probe

    if not 1 <= args.max <= 65536:
        raise LinkError(f"--max {args.max}: scan 1..65536 addresses")
    if not 0 < args.move_pct <= 50:
        raise LinkError(f"--move-pct {args.move_pct}: use 0 < PCT <= 50")
    rig = load_rig(args.rig)
    if args.move and not args.yes and not _confirm(
            f"--move runs the drives behind {args.url} at {args.move_pct:g} % of full scale for about a second, "
            "then stops them. Is the machine clear?"):
        print("hil link probe: --move not confirmed (answer y, or pass --yes); nothing was written")
        return 2
    result = probe(args.url, rig, max_address=args.max, move=args.move, move_pct=args.move_pct)
    fragment = result.fragment()
    if args.out:
        from pathlib import Path

        Path(args.out).write_text(fragment)
    if args.json:
        best = result.best
        print(json.dumps({
            "device": result.device, "requests": result.requests, "elapsed_s": result.elapsed_s,
            "answering": result.answering, "coils": result.bits["coils"],
            "discrete_inputs": result.bits["discrete_inputs"], "counters": result.counters, "moved": result.moved,
            "best": best.name if best else None,
            "not_measured": best.unmeasured if best else {},  # rig key -> why the probe could not measure it
            "candidates": [{"name": c.name, "fits": c.fits, "score": c.score, "reasons": c.reasons}
                           for c in sorted(result.candidates, key=lambda c: -c.score)],
            "fragment": fragment,
        }, indent=2, default=float))
        return 0 if best else 1
    print(f"{result.device}: {result.requests} requests in {result.elapsed_s:.2f} s")
    for table in ("holding", "input"):
        runs = ", ".join(f"{s}..{s + n - 1}" for s, n in result.answering[table]) or "none"
        print(f"  {table} registers answering: {runs}")
    print(f"  coil 0: {'answers' if result.bits['coils'] else 'exception'}; "
          f"discrete input 0: {'answers' if result.bits['discrete_inputs'] else 'exception'}")
    for table in ("holding", "input"):
        if result.counters[table]:
            print(f"  counting up: {table} {result.counters[table]}")
        if result.moved[table]:
            print(f"  moved with the setpoint: {table} {result.moved[table]}")
    for table in ("holding", "input"):
        dec = result.decoded[table]
        if dec:
            print(f"  {table} values (last sample):")
            for a, d in sorted(dec.items()):
                pairs = "  ".join(f"{k} {v:.6g}" for k, v in d.items() if k != "uint16" and not k.startswith("int32"))
                print(f"    {a:5d}  0x{int(d['uint16']):04x} {int(d['uint16']):6d}  {pairs}")
    print("  candidate maps:")
    for c in sorted(result.candidates, key=lambda c: -c.score):
        print(f"    {'fits' if c.fits else 'no  '} {c.score:5.1f}  {c.name}" + ("" if c.fits else f": {c.reasons[0]}"))
    print(fragment, end="")
    if args.out:
        print(f"suggested fragment written to {args.out}")
    return 0 if result.best else 1


def _watch(args) -> int:
    import sys
    import time

    if not 0.1 <= args.rate <= 1000:
        raise LinkError(f"--rate {args.rate}: use 0.1..1000 Hz")
    rig = load_rig(args.rig)
    link = open_link(args.url, rig)
    link.open()  # no context manager: watching must not send stop to a PLC that is running
    period = 1.0 / args.rate
    print_every = max(1, int(round(args.rate / 10)))  # at most ten lines a second
    rtts: list[float] = []
    t0 = time.monotonic()
    n = 0
    try:
        for notice in link.notices:
            print(f"note: {notice}")
        next_t = t0
        while not args.duration or time.monotonic() - t0 < args.duration:
            fb = link.read()
            n += 1
            rtts.append(link.last_read_rtt_s)
            if n % print_every == 0 or n == 1:
                elapsed = time.monotonic() - t0
                rate = (n - 1) / elapsed if elapsed > 0 else 0.0
                print(f"{elapsed:8.2f} s  {rate:6.1f} Hz  0x{fb.status_word:04x} {','.join(Status.names(fb.status_word)):<16}"
                      f" hoist {fb.hoist_speed_rpm:8.1f} rpm {fb.hoist_force_N:9.1f} N  crowd {fb.crowd_speed_rpm:8.1f}"
                      f" rpm {fb.crowd_force_N:9.1f} N  echo {fb.heartbeat_echo:5d} cycle {fb.cycle_counter:5d}",
                      flush=True)
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
    elapsed = time.monotonic() - t0
    rtts.sort()
    if rtts:
        print(f"{n} reads in {elapsed:.2f} s: {n / elapsed:.1f} Hz achieved ({args.rate:g} Hz asked); read round trip "
              f"median {rtts[len(rtts) // 2] * 1e3:.2f} ms, max {rtts[-1] * 1e3:.2f} ms", file=sys.stdout)
    return 0


def _canopen_check(args) -> int:
    from plc_interface.canopen_check import check_canopen

    if not 0 <= args.listen <= 60:
        raise LinkError(f"--listen {args.listen}: use 0..60 s")
    checks = check_canopen(args.url, load_rig(args.rig), listen_s=args.listen)
    for c in checks:
        print(f"  {c.status:4}  {c.name:<36} {c.detail}")
    failed = sum(c.status == "FAIL" for c in checks)
    print(f"{args.url}: {'OK' if not failed else f'{failed} check(s) failed'}")
    return 1 if failed else 0
