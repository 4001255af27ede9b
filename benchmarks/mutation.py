"""Mutation testing of the code that protects the machine or decides a verdict (mutmut).

    python -m benchmarks.mutation                 # the full scope -> benchmarks/MUTATION.md
    python -m benchmarks.mutation --scope fast --check   # the CI scope: exit 1 on an unexplained survivor

mutmut changes one thing at a time in the scoped modules (an operator, a constant, a boundary,
a removed argument) and runs the tests that cover the changed function; a mutant the tests do
not notice "survives". A survivor is either a gap in the tests or an equivalent mutant (no
observable behaviour changes). Equivalent mutants are not silenced: each is matched by a rule
in EQUIVALENT below that says why, and listed in the report with it. `--check` fails on any
survivor (or timeout) no rule explains, so a new unprotected check shows in CI.

Scopes (SCOPES): each a set of modules and the tests that guard them. The fast scope runs in
`make test`; the full scope with `make mutate`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPORT = Path(__file__).resolve().parent / "MUTATION.md"

# module file -> the tests that guard it
SCOPES: dict[str, dict[str, list[str]]] = {
    "fast": {
        "planner/signal.py": ["tests/test_signal_chain.py", "tests/test_export.py"],
        # PLC side: the scan logic (state machine, watchdog, NE43, fault latch) and the write-path
        # range check of the emulated PLC, each with transport-free tests that run in milliseconds.
        "plc_interface/plc_logic.py": ["tests/test_plc_logic.py"],
        "plc_interface/write_check.py": ["tests/test_write_check.py"],
    },
}
SCOPES["full"] = {**SCOPES["fast"]}
# PLC side: the register map and codec, the Link seam and the Modbus link's error handling.
SCOPES["full"].update({
    "plc_interface/write_check.py": ["tests/test_write_check.py", "tests/test_plc_write_check.py"],
    "plc_interface/registers.py": ["tests/test_registers.py", "tests/test_register_codec.py"],
    "plc_interface/regmap.py": ["tests/test_registers.py", "tests/test_register_codec.py", "tests/test_write_check.py"],
    "plc_interface/link.py": ["tests/test_link_seam.py", "tests/test_link_errors.py"],
    "plc_interface/modbus_link.py": ["tests/test_link_errors.py"],
})
# verdict side: the comparison and its limits, the constraint table, supervision and safe stop,
# the FMU parameter plumbing
SCOPES["full"].update({
    "logs/compare.py": ["tests/test_logs_compare.py", "tests/test_compare_verdict.py", "tests/test_compare_signals.py",
                        "tests/test_compare_rows.py"],
    "logs/limits.py": ["tests/test_compare_verdict.py"],
    "planner/constraints.py": ["tests/test_constraints_table.py"],
    "hil/supervision.py": ["tests/test_supervision_checks.py"],
    "hil/stops.py": ["tests/test_safe_stop.py"],
    "fmu/params.py": ["tests/test_fmu_parameters.py"],
    "fmu/variables.py": ["tests/test_fmu_parameters.py"],
})


@dataclass(frozen=True)
class Rule:
    """A kind of mutant that changes no observable behaviour, and why."""

    name: str
    removed: str  # regex on the original line
    added: str  # regex on the mutated line
    why: str


EQUIVALENT = [
    Rule("asarray-dtype-float",
         r"np\.asarray\((\w+), dtype=float\)", r"np\.asarray\((\w+), (dtype=None)?\s*\)",
         "np.asarray(x, dtype=float) -> np.asarray(x): every numeric input (int, bool, float, arrays of "
         "them) is promoted to float64 by the arithmetic that follows (division by a float, np.clip with "
         "float bounds, np.where with a float branch), so values and dtypes of the results are the same."),
    # PLC side
    Rule("plc-first-scan-overwrites-heartbeat-state",
         r"^self\._(last_heartbeat: int \| None = None|heartbeat_change_s = 0\.0|armed = False)$",
         r"^self\._(last_heartbeat: int \| None = \"\"|heartbeat_change_s = (None|1\.0)|armed = (None|True))$",
         "PlcLogic.__init__'s watchdog state before the first scan: the first scan always sees the heartbeat "
         "change (no int equals None or \"\"), which sets _last_heartbeat and _heartbeat_change_s to that scan's "
         "values before anything reads them, and _armed is then assigned from the control word; a start of "
         "None or True for _armed changes nothing, because with the timer just set the watchdog cannot trip "
         "in that scan (now - now = 0 is not > watchdog_s)."),
    Rule("plc-initial-control-word-without-reset-bit",
         r"^self\._prev_control = 0$", r"^self\._prev_control = 1$",
         "PlcLogic.__init__'s previous control word is only read for its FAULT_RESET bit (bit 2, value 4) to "
         "find a rising edge; 1 is the ENABLE bit, so 'reset bit was clear before the first scan' holds for 0 "
         "and 1 alike."),
    Rule("plc-status-word-first-bit",
         r"^word \|= Status\.(READY|FAULT)$", r"^word = Status\.(READY|FAULT)$",
         "PlcLogic.status_word starts from word = 0 and READY (no fault) or FAULT (a fault) is the first bit "
         "set on each branch: 0 | bit == bit, so `word = bit` gives the same word."),
    Rule("from-bytes-default-big",
         r'int\.from_bytes\((.+), "big"\)', r"int\.from_bytes\((.+), \)",
         "int.from_bytes(b, \"big\") -> int.from_bytes(b): since Python 3.11 (the project's minimum) byteorder "
         "defaults to \"big\", so the call is the same."),
    Rule("plc-run-blocked-none",
         r"^self\._run_blocked = False", r"^self\._run_blocked = None",
         "PlcLogic._run_blocked is only read as `not self._run_blocked`: None and False are both falsy, "
         "so run is obeyed in the same scans (it is set to a bool whenever run is clear or the PLC is local)."),
    Rule("modbus-wrote-flag-none",
         r"^self\._wrote_since_heartbeat = False$", r"^self\._wrote_since_heartbeat = None$",
         "ModbusLink._wrote_since_heartbeat is only read as `if not self._wrote_since_heartbeat`: None and "
         "False are both falsy, so the heartbeat goes out alone in the same cases."),
    Rule("modbus-second-attempt-label",
         r"^for attempt in \(0, 1\):$", r"^for attempt in \(0, 2\):$",
         "ModbusLink._request only compares the attempt with 0 (reconnect on the first, report on the "
         "second); the second attempt's label, 1 or 2, is never read otherwise."),
    Rule("modbus-unreachable-assertion",
         r'^raise AssertionError\("unreachable"\)', r"^raise AssertionError\((None|\"XXunreachableXX\"|\"UNREACHABLE\")\)",
         "The line after ModbusLink._request's two attempts cannot run (each attempt returns or raises; "
         "it is there for type checkers), so its message is never seen."),
    Rule("modbus-client-socket-attr",
         r'^port = getattr\(self\.client, "socket", None\)$', r'^port = getattr\(self\.client, "socket", \)$',
         "ModbusLink._set_timeout: pymodbus's sync clients (ModbusTcpClient, ModbusSerialClient) always have a "
         "`socket` attribute (None until connected), so getattr's default is never used."),
    Rule("rtu-parity-default-case",
         r'^parity_in = q\.pop\("parity", "N"\)$', r'^parity_in = q\.pop\("parity", "n"\)$',
         "The parity option is looked up lower-cased (PARITY[parity_in.lower()]): a default of \"n\" maps "
         "to \"N\" exactly as \"N\" does."),
    Rule("rtu-framer-is-pymodbus-default",
         r"ModbusSerialClient\(self\.port, framer=FramerType\.RTU, ",
         r"ModbusSerialClient\(self\.port, baudrate=",
         "ModbusSerialClient's framer defaults to FramerType.RTU (pymodbus 3.x), so dropping the explicit "
         "framer builds the same client; it is spelled out for the reader."),
    Rule("split-first-field-maxsplit",
         r'url\.split\(":", 1\)\[0\]', r'url\.split\(":", (2)?\s*\)\[0\]',
         "open_link takes the scheme as the first field of url.split(\":\"): the first field is the same "
         "whatever the maxsplit (1, 2 or none)."),
    Rule("url-option-int-base0-reparse",
         r"^if value is None and kind is int:", r"^if value is None or kind is int:",
         "url_option: re-parsing an integer that int(text) already parsed with int(text, 0) either gives "
         "the same number (decimal digits, sign, spaces, underscores) or fails on a leading zero, which "
         "the code catches and keeps the first value; so the value and every message are the same."),
    Rule("log-one-string-argument",
         r'^log\.(debug|info|warning|error)\("%s", ([\w.\[\]-]+)\)$', r'^log\.(debug|info|warning|error)\(([\w.\[\]-]+)\)$',
         "log.warning(\"%s\", text) -> log.warning(text): logging %-formats a message only when arguments are "
         "given (LogRecord.getMessage), so a lone string is logged verbatim, '%' and all: the same record text."),
    # verdict side
    Rule("constraint-sense-sign",
         r'op = "<=" if SENSE\[NAMES\.index\(n\)\] > 0 else', r'op = "<=" if SENSE\[NAMES\.index\(n\)\] >= 0 else',
         "planner.constraints.describe_violations: SENSE holds only +1 and -1 (never 0), so `> 0` and `>= 0` pick "
         "the same operator for every constraint."),
    Rule("supervisor-flag-none",
         r"self\._(tracking_alarmed|seen_running|echo_seen|no_echo_said|remote_seen) = False", r"self\._\w+ = None",
         "hil.supervision.Supervisor: these flags are only read in boolean context (`not flag`, `flag or x`), "
         "where None and False are the same."),
    Rule("supervisor-counter-since-initial",
         r"self\._counter_since_ns = 0$", r"self\._counter_since_ns = (None|1)$",
         "hil.supervision.Supervisor: `_counter` starts as None, which no counter equals, so the first "
         "cycle overwrites `_counter_since_ns` before it is ever read."),
    Rule("supervisor-echo-lag-floor",
         r"self\.echo_lag = max\(3, ", r"self\.echo_lag = max\(math\.ceil\(plc_cycle_s",
         "hil.supervision.Supervisor: ceil(plc_cycle_s / cycle_s) >= 1 for the positive times the rig allows, "
         "so its + 2 is already >= 3 and the explicit floor of 3 never decides."),
    Rule("supervisor-persist-key",
         r'c = self\._persist\("heartbeat_echo", stale\)', r"c = self\._persist\((None|\"\w+\"), stale\)",
         "hil.supervision.Supervisor._persist: the kind only names a counter in a dict, and the heartbeat-echo "
         "check is its only user, so any other name counts the same."),
    Rule("supervisor-persist-default",
         r"n = self\._count\.get\(kind, 0\) \+ 1 if deviating else 0",
         r"n = self\._count\.get\(kind, (None|1)?\s*\) \+ 1 if deviating else 0",
         "hil.supervision.Supervisor._persist: its only caller reaches it first in the cycle the echo is first "
         "seen fresh (not deviating), which stores 0, so the default is never read when deviating."),
    Rule("supervisor-tracking-alpha-cap",
         r"alpha = min\(1\.0, self\.cycle_s / window\)", r"alpha = min\(2\.0, self\.cycle_s / window\)",
         "hil.supervision.Supervisor._tracking: window = max(tracking_alarm_s, cycle_s) >= cycle_s, so "
         "cycle_s / window <= 1 and a cap of 2 equals the cap of 1."),
    # logs/compare.py
    Rule("compare-plan-order-ties",
         r"if np\.any\(t_plan\[1:\] < t_plan\[:-1\]\):", r"if np\.any\(t_plan\[1:\] <= t_plan\[:-1\]\):",
         "logs.compare.align: sorting also a plan that is in order but repeats a time gives the same plan, since "
         "the sort is stable (kind=\"stable\") and a stable sort of a non-decreasing array is the identity."),
    Rule("compare-parabola-denominator",
         r"^if den < 0:$", r"^if den (<= 0|< 1):$",
         "logs.compare._best_lag: den = y0 - 2·y1 + y2 is always negative there: np.argmax returns the first "
         "maximum, so score[i-1] < score[i] and score[i+1] <= score[i] (both finite, checked just before)."),
    Rule("compare-curved-part-equality",
         r"^if not num\[i\] \* num\[i\] / \(norm_p \* norm_p\) \* \(1\.0 - straight\) > resid\[i\]:$",
         r"^if not num\[i\] \* num\[i\] / \(norm_p \* norm_p\) \* \(1\.0 - straight\) >= resid\[i\]:$",
         "logs.compare._best_lag: the two sides are a product and a difference of sums over measured samples, "
         "equal only by coincidence of rounding (never in a test or a run); tests/test_compare_signals.py puts "
         "the straight share 1e-9 either side of the equality and finds each side's answer."),
    Rule("compare-peak-inside-window",
         r"^if 0 < i < len\(score\) - 1 and np\.isfinite\(score\[i - 1\]\) and np\.isfinite\(score\[i \+ 1\]\):$",
         r"^if 0 (<=|<) i (<=|<) len\(score\) (- 1|\+ 1) and np\.isfinite\(score\[i - 1\]\) and np\.isfinite\(score\[i \+ 1\]\):$",
         "logs.compare._best_lag: a peak on the window's edge (i = 0 or the last) has already returned NaN, "
         "so 0 < i < len - 1 holds there and widening either bound (<=, + 1) admits no other i."),
    Rule("compare-lag-core-length",
         r"^if m < 4 or norm_p == 0\.0:$", r"^if m < 4 and norm_p == 0\.0:$",
         "logs.compare.lag_s: m = n - 2k >= 4 always (n >= 8 samples, k <= n // 4), so the test is norm_p == 0 "
         "alone; and a plan whose core is all zeros correlates 0 at every lag, which _best_lag already reports as "
         "NaN (no positive correlation): skipping the check gives the same NaN."),
    Rule("compare-window-sums-slice-end",
         r"^enter, leave = a\[m : m \+ lags - 1\], a\[: lags - 1\]$", r"^enter, leave = a\[m : m \+ lags \+ 1\], a\[: lags - 1\]$",
         "logs.compare.lag_s: m + lags - 1 = (n - 2k) + (2k + 1) - 1 = n, the array's length: the slice already "
         "ends at the end of a, and a slice past it is cut to the same rows (numpy and Interpolated alike)."),
    Rule("compare-peak-of-no-plan-unreachable",
         r"^peak = (float\(np\.max\(np\.abs\(y_plan\[np\.isfinite\(y_plan\)\]\)\)\) if np\.any\(np\.isfinite\(y_plan\)\)|max\(abs\(ext\[0\]\), abs\(ext\[1\]\)\) if ext) else 0\.0$",
         r"^peak = (float\(np\.max\(np\.abs\(y_plan\[np\.isfinite\(y_plan\)\]\)\)\)|max\(abs\(ext\[0\]\), abs\(ext\[1\]\)\)) "
         r"if ((\(np\.any\(np\.isfinite\(y_plan\)\)\)|\(ext\)) or True else 0\.0|(np\.any\(np\.isfinite\(y_plan\)\)|ext) else 1\.0)$",
         "logs.compare.signal_stats: the planned peak is only computed after a non-empty alignment, which needs "
         "two finite plan samples, so the plan always has a finite value and the fallback (0.0) is never taken."),
    Rule("compare-correlate-method-default",
         r'sps\.correlate\(a, core, mode="valid", method="auto"\)', r'sps\.correlate\(a, core, mode="valid", \)',
         "logs.compare._sliding_dot: scipy.signal.correlate's method defaults to \"auto\", so the call is the same."),
    Rule("compare-correlate-block-method",
         r'block, mode="valid", method="fft"\)$', r'block, mode="valid", \)$',
         "logs.compare._sliding_dot: per block \"auto\" (the default) picks direct or FFT correlation by their "
         "estimated speed; both compute the same sums (to float rounding: 1e-12 relative here). \"fft\" is named "
         "because the blocks are long; the figures a user reads are the same."),
    Rule("compare-overruns-count-unused",
         r"if over is not None and len\(over\) else 0$", r"if over is not None and len\(over\) else 1$",
         "logs.compare.compare_run: the overrun count is read only for the note of a recording with /timing "
         "overruns (pct is not None exactly when over is non-empty), where it is counted, not defaulted."),
    Rule("compare-nominal-volume-limits-default",
         r'\.get\("limits", \{\}\)\.get\("V_n_m3"\)', r'\.get\("limits", (None)?\s*\)\.get\("V_n_m3"\)',
         "logs.compare.nominal_volume_m3: a TOML without [limits] then raises AttributeError (None.get), which "
         "the same try catches to go on to the next attachment, exactly where {}.get gives None and it goes on."),
    Rule("compare-objective-volume-zero",
         r"^if not V_m3 or V_m3 <= 0:$", r"^if not V_m3 or V_m3 < 0:$",
         "logs.compare.objective_J: V_m3 == 0 is already caught by `not V_m3`."),
    Rule("compare-cumulative-short-unused",
         r"^return t, np\.zeros_like\(t\)$", r"^return t, np\.zeros_like\(None\)$",
         "logs.compare._cumulative: with fewer than two finite samples its only caller, _integral_J, returns None "
         "on the length of the times and never reads the integral."),
    Rule("compare-align-plan-dtype",
         r"^t_plan, y_plan = np\.asarray\(t_plan, float\), np\.asarray\(y_plan, float\)$",
         r"^t_plan, y_plan = np\.asarray\(t_plan, (float|None)?\s*\), np\.asarray\(y_plan, (float|None)?\s*\)$",
         "logs.compare.align: the plan's arrays are only read by np.isfinite, comparisons, a stable argsort and "
         "np.interp (which computes and returns float64 whatever numeric dtype its xp and fp have); nothing of the "
         "plan is returned, so its dtype changes no result (the feedback's arrays, which are returned, are "
         "checked to come out as float64)."),
    Rule("numpy-sort-kind-case",
         r'np\.argsort\((t_plan|t_all), kind="stable"\)', r'np\.argsort\((t_plan|t_all), kind="STABLE"\)',
         "numpy reads a sort kind case-insensitively (np.argsort(x, kind=\"STABLE\") is the stable sort)."),
    Rule("compare-temporary-column-label",
         r'(spill\.column\("(plan t_s|plan value|t_s|planned|actual)"\)|cols\.spill_blocks\(spill, "plan (t_s|value)")',
         r'(spill\.column\((None|"XX(plan t_s|plan value|t_s|planned|actual)XX"|"(PLAN T_S|PLAN VALUE|T_S|PLANNED|ACTUAL)")\)'
         r'|cols\.spill_blocks\(spill, (None|"XXplan (t_s|value)XX"|"PLAN (T_S|VALUE)"))',
         "logs.compare._align_spilled: the label of a temporary spilled column is only shown by its repr (the file "
         "is numbered, not named); the columns are returned by position, and no message a user reads names them."),
    Rule("compare-plan-window-length-unused",
         r"^plan = Interpolated\(None, 0, tp, yp\)$", r"^plan = Interpolated\(None, (None|1), tp, yp\)$",
         "logs.compare._align_spilled: this Interpolated is only asked for window() (the stretch of the plan that "
         "brackets a block); its length n is read only when it is sliced as a column, which it never is."),
    Rule("compare-lag-grid-empty",
         r"^n = max\(0, math\.ceil\(\(stop - t0\) / dt\)\)", r"^n = max\(1, math\.ceil\(\(stop - t0\) / dt\)\)",
         "logs.compare._lag_s_spilled: a grid of 0 or 1 points both leave m = n - 2k < 4 (k >= 1), so the lag is "
         "NaN either way."),
    Rule("compare-streamed-helpers-on-arrays",
         r"^(return Derived\(power, \*args\) if is_spilled\(\*args\) else power\(\*args\)"
         r"|power_W = Derived\(lambda \*v: sum\(v\), \*p_cols\) if is_spilled\(\*p_cols\) else sum\(p_cols\)"
         r"|steps = Diff\(t\) if is_spilled\(t\) else np\.diff\(t\))$",
         r" if \(is_spilled\(\*?(args|p_cols|t)\)\) or True else ",
         "logs.compare: taking the block-at-a-time form (Derived, Diff) for in-memory arrays too gives the same "
         "figures: the streamed helpers read an array as blocks of it (a power summed per sample, a median that "
         "is exact), which the tests of the streamed path check against the arrays to 1e-9."),
    Rule("compare-cut-reason-only-when-truncated",
         r'why = "; "\.join\(x for x in \(rec\.cut_reason if rec\.truncated else ""',
         r'why = "; "\.join\(x for x in \(rec\.cut_reason if \(rec\.truncated\) or True else ""',
         "logs.compare.compare_run: read_recording sets cut_reason only for a truncated recording (\"\" when the "
         "file is complete), so reading it whatever truncated says adds nothing to the note."),
    Rule("xml-encoding-case",
         r'<\?xml version="1\.0" encoding="UTF-8"\?>', r'<\?xml version="1\.0" encoding="utf-8"\?>',
         "fmu.variables: XML encoding names are case-insensitive (XML 1.0, section 4.3.3), so 'utf-8' and "
         "'UTF-8' declare the same encoding to every parser."),
    Rule("fmu-int-param-unit",
         r'add\(name, "Integer", "parameter", unit, int\(get\(rig\)\), desc, bounds\)',
         r'add\(name, "Integer", "parameter", None, int\(get\(rig\)\), desc, bounds\)',
         "fmu.variables.variable_table: every row of RIG_INT_PARAMS has unit None (an FMI Integer carries "
         "no unit), so passing None instead of the row's unit builds the same table."),
    Rule("fmu-scan-boulder-bounds",
         r'add\(name, "Real", "parameter", unit, start, desc, bounds\)$',
         r'add\(name, "Real", "parameter", unit, start, desc, (None)?\s*\)$',
         "fmu.variables.variable_table: this loop adds SCAN_BOULDER_REAL, whose rows all have bounds {} "
         "(a boulder may lie anywhere), and add() treats None and {} alike (`bounds or {}`)."),
    Rule("fmu-description-text",
         r'add\("(surface_k|scan_boulder_count)", "Integer", "parameter", None, 0, "[^"]+"',
         r'add\("(surface_k|scan_boulder_count)", "Integer", "parameter", None, 0, "(XX[^"]+XX|[^"a-z]+|[^"A-Z]+)"',
         "fmu.variables.variable_table: a changed description text of one of these two variables changes "
         "only the words FMI tools show beside it; name, reference, start, range and the model are the same."),
]


def _split_diff(out: str) -> tuple[str, str]:
    removed = " ".join(line[1:].strip() for line in out.splitlines() if line.startswith("-") and not line.startswith("---"))
    added = " ".join(line[1:].strip() for line in out.splitlines() if line.startswith("+") and not line.startswith("+++"))
    return removed, added


# One process for every survivor's diff: `mutmut show` per survivor costs about a second each
# (it loads every mutated file), which would dominate the fast scope once survivors are
# equivalent ones. Falls back to `mutmut show` if mutmut's internals move.
_DIFFS = """
import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
print(json.dumps({n: get_diff_for_mutant(n) for n in json.load(sys.stdin)}))
"""


def _diffs(names: list[str], cwd: Path) -> dict[str, tuple[str, str]]:
    if not names:
        return {}
    r = subprocess.run([sys.executable, "-c", _DIFFS], cwd=cwd, input=json.dumps(names), capture_output=True, text=True)
    if r.returncode == 0:
        return {n: _split_diff(d) for n, d in json.loads(r.stdout).items()}
    return {n: _split_diff(subprocess.run(["mutmut", "show", n], cwd=cwd, capture_output=True, text=True).stdout)
            for n in names}


def explain(removed: str, added: str) -> Rule | None:
    for rule in EQUIVALENT:
        if re.search(rule.removed, removed) and re.search(rule.added, added):
            return rule
    return None


def _module_of(mutant: str) -> str:
    # planner.signal.x_rpm_to_mA__mutmut_4 -> planner/signal.py
    parts = mutant.split(".")
    mod = [p for p in parts if not p.startswith(("x_", "x\u01c1"))]
    return "/".join(mod[:-1] if "__mutmut_" in mod[-1] else mod) + ".py"


def run(scope: str, workdir: Path | None = None, only: list[str] | None = None) -> dict:
    """Run mutmut over `scope` (or the modules of it named in `only`) in a scratch copy; return the results."""
    modules = SCOPES[scope]
    if only:
        unknown = sorted(set(only) - set(modules))
        if unknown:
            raise SystemExit(f"--module {unknown[0]}: not in scope {scope!r} (it has: {', '.join(sorted(modules))})")
        modules = {m: modules[m] for m in only}
    tests = sorted({t for ts in modules.values() for t in ts})
    work = workdir or ROOT / "build" / f"mutation-{scope}"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    # A scratch copy with its own mutmut settings, so the project's tree and any running test
    # session are left alone.
    for item in ("planner", "plc_interface", "fmu", "hil", "logs", "tests", "docs"):
        shutil.copytree(ROOT / item, work / item, ignore=shutil.ignore_patterns("__pycache__", "build"))
    py = tomllib.loads((ROOT / "pyproject.toml").read_text())
    pytest_ini = py.get("tool", {}).get("pytest", {}).get("ini_options", {})
    (work / "pyproject.toml").write_text(
        "[tool.mutmut]\n"
        'source_paths = ["planner", "plc_interface", "hil", "logs", "fmu"]\n'
        f"only_mutate = {sorted(modules)!r}\n".replace("'", '"')
        + f"pytest_add_cli_args_test_selection = {tests!r}\n".replace("'", '"')
        + 'also_copy = ["planner", "plc_interface", "hil", "logs", "fmu", "docs"]\n'
        "[tool.pytest.ini_options]\n"
        f"markers = {pytest_ini.get('markers', [])!r}\n".replace("'", '"')
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    t0 = time.perf_counter()
    r = subprocess.run(["mutmut", "run", "--max-children", str(os.cpu_count() or 1)], cwd=work, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"mutmut run failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    res = subprocess.run(["mutmut", "results", "--all", "true"], cwd=work, capture_output=True, text=True).stdout
    mutants = {}
    for line in res.splitlines():
        m = re.match(r"\s*(\S+): (\S.*)$", line)
        if m:
            mutants[m.group(1)] = m.group(2).strip()
    explained, unexplained = {}, {}
    open_ = [n for n, s in mutants.items() if s in ("survived", "timeout", "no tests", "suspicious")]
    diffs = _diffs(open_, work)
    for name in open_:
        status = mutants[name]
        removed, added = diffs[name]
        rule = explain(removed, added)
        (explained if rule and status == "survived" else unexplained)[name] = (status, removed, added,
                                                                             rule.name if rule else "")
    return {"scope": scope, "modules": modules, "mutants": mutants, "explained": explained,
            "unexplained": unexplained, "wall_s": wall}


def report(results: list[dict]) -> str:
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = ["# Mutation testing report", "",
             f"Written by `python -m benchmarks.mutation` on {stamp} (mutmut). Each mutant is one small change "
             "to a scoped module; killed = a test failed, survived = no test noticed. Equivalent survivors "
             "are listed with the rule that says why they change nothing; any other survivor is a gap.", ""]
    rules = {r.name: r for r in EQUIVALENT}
    for res in results:
        lines += [f"## Scope `{res['scope']}` ({res['wall_s']:.0f} s)", "",
                  "| module | guarded by | mutants | killed | survived | equivalent | timed out | "
                  "killed of non-equivalent |", "|---|---|---|---|---|---|---|---|"]
        for module, tests in res["modules"].items():
            ms = {n: s for n, s in res["mutants"].items() if _module_of(n) == module}
            killed = sum(s == "killed" for s in ms.values())
            eq = sum(n in res["explained"] for n in ms)
            surv = sum(s == "survived" for s in ms.values())
            tout = sum(s == "timeout" for s in ms.values())
            non_eq = len(ms) - eq
            share = f"{100 * killed / non_eq:.1f} %" if non_eq else "–"
            lines.append(f"| `{module}` | {', '.join(f'`{t}`' for t in tests)} | {len(ms)} | {killed} | {surv} | "
                         f"{eq} | {tout} | {share} |")
        lines.append("")
        if res["unexplained"]:
            lines += ["**Unexplained survivors (gaps in the tests):**", ""]
            for n, (status, removed, added, _) in sorted(res["unexplained"].items()):
                lines.append(f"- `{n}` ({status}): `{removed}` → `{added}`")
            lines.append("")
        else:
            lines += ["No unexplained survivor.", ""]
        if res["explained"]:
            lines += ["**Equivalent survivors:**", ""]
            by_rule: dict[str, list[str]] = {}
            for n, (_, _, _, rule) in res["explained"].items():
                by_rule.setdefault(rule, []).append(n)
            for rule, names in by_rule.items():
                lines.append(f"- {len(names)} × *{rule}*: {rules[rule].why} ({', '.join(f'`{n}`' for n in sorted(names))})")
            lines.append("")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.mutation", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scope", choices=sorted(SCOPES), default="full")
    ap.add_argument("--check", action="store_true", help="exit 1 when a survivor is not explained as equivalent")
    ap.add_argument("--module", action="append", default=None, metavar="PATH",
                    help="mutate only this module of the scope (repeatable); the report is then printed, "
                         "not written, unless --out is given")
    ap.add_argument("--out", default=None, help=f"report file (default: {REPORT} for the whole full scope, none for fast)")
    ap.add_argument("--workdir", default=None, metavar="DIR",
                    help="scratch copy to run in (default: build/mutation-SCOPE); two runs at once need two")
    args = ap.parse_args(argv)
    if shutil.which("mutmut") is None:
        print("mutmut is not installed: pip install -e '.[test]'", file=sys.stderr)
        return 2
    res = run(args.scope, Path(args.workdir) if args.workdir else None, only=args.module)
    text = report([res])
    out = Path(args.out) if args.out else (REPORT if args.scope == "full" and not args.module else None)
    if out is not None:
        out.write_text(text)
        print(f"wrote {out}")
    n = len(res["mutants"])
    killed = sum(s == "killed" for s in res["mutants"].values())
    print(f"mutation scope {args.scope}: {n} mutants, {killed} killed, {len(res['explained'])} equivalent, "
          f"{len(res['unexplained'])} unexplained, {res['wall_s']:.0f} s")
    for name, (status, removed, added, _) in sorted(res["unexplained"].items()):
        print(f"  {status}: {name}: {removed} -> {added}")
    return 1 if args.check and res["unexplained"] else 0


if __name__ == "__main__":
    sys.exit(main())
