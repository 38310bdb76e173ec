"""``vnngen check DIR``: is a benchmark folder complete and readable by a verifier?

Checks, each reported as one line naming the file (nothing is repaired):

- ``instances.csv`` exists, has no header, three fields per row, positive timeouts summing to at
  most 6 hours (the VNN-COMP rule); ``pool.csv`` (if present) likewise, without the sum rule;
- every listed file exists (plain or ``.gz``); ``README.md`` and ``generate_properties.py`` exist;
- every distinct network loads with ``checker.io.onnx_graph.load_network`` (the verifier's own
  reader: supported operators, finite weights) and passes ``onnx.checker``;
- every property parses with ``checker.io.vnnlib`` when that parser is available, else with a
  structural reader here (balanced s-expressions, ``X_0..`` / ``Y_0..`` declared contiguously);
  either way the declared variables must match the network's input and output sizes;
- the competition's reader conventions (``vnngen.portability``: the property's term shapes as
  alpha-beta-CROWN, nnenum, NeuralSAT and the scoring script read them; the network's graph
  rules of nnenum's ONNX loaders, and the chain as nnenum reads it equal to onnxruntime at a few
  box points): reported as ``portability`` per folder; with ``require_portable`` (``vnngen check
  --portable``) each broken convention is a problem too. The ``skip``, ``percell`` and ``io``
  forms break them on purpose (they are for tools that read linear terms).
"""
from __future__ import annotations

import csv
import gzip
import os
import re
from dataclasses import dataclass, field

from checker.errors import token
from checker.instance import outside_reason
from vnngen._generate_properties import BUDGET_S
from checker.errors import InputError

__all__ = ["CheckReport", "check_benchmark"]

_DECL = re.compile(r"\(\s*declare-const\s+([XY])_(\d+)\s+Real\s*\)", re.ASCII)


@dataclass
class CheckReport:
    """Result of a folder check: counts and the problems found (empty = valid)."""

    folder: str
    n_instances: int = 0
    n_pool: int = 0
    n_networks: int = 0
    n_properties: int = 0
    timeout_sum_s: float = 0.0
    parser: str = ""
    problems: list[str] = field(default_factory=list)
    portability: list[str] = field(default_factory=list)   # reader conventions broken

    @property
    def ok(self) -> bool:
        """No problem found."""
        return not self.problems


def _read_text(path: str) -> str:
    """Text of a plain or gzipped file."""
    if path.endswith(".gz"):
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            return fh.read()
    with open(path, encoding="utf-8") as fh:
        return fh.read()


def _find(folder: str, rel: str) -> str | None:
    """Path of a listed file or its .gz, None if neither exists."""
    for cand in (rel, rel + ".gz"):
        p = os.path.join(folder, cand)
        if os.path.isfile(p):
            return p
    return None


def _read_csv(path: str, rep: CheckReport) -> list[tuple[str, str, float]]:
    """Rows of an instances-style csv; problems go to the report.

    A row whose network or property path leaves the folder (absolute, ``..`` out of it, or a
    link whose real path is outside) is reported and dropped, so no check ever reads the file
    it points at.
    """
    folder = os.path.dirname(os.path.abspath(path))
    rows = []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            table = list(csv.reader(fh))
    except (UnicodeDecodeError, csv.Error) as exc:
        rep.problems.append(f"{path}: not a text CSV file ({type(exc).__name__}): write it as "
                            "UTF-8 text, 'onnx,vnnlib,timeout' per line")
        return rows
    for n, row in enumerate(table, start=1):
        where = f"{path}:{n}"
        if len(row) != 3:
            rep.problems.append(f"{where}: expected onnx,vnnlib,timeout, got {len(row)} "
                                f"field(s) starting {token(row[0] if row else '')}")
            continue
        try:
            t = float(row[2])
        except ValueError:
            rep.problems.append(f"{where}: timeout {token(row[2])} is not a number "
                                "(no header line allowed)")
            continue
        if not t > 0:
            rep.problems.append(f"{where}: timeout must be > 0, got {t:g}")
        net, prop = row[0].strip(), row[1].strip()
        bad = [f"{what} {reason}" for what, rel in (("network", net), ("property", prop))
               for reason in [_outside(folder, rel)] if reason]
        if bad:
            rep.problems += [f"{where}: {b} (fix: list files inside the folder, or copy a "
                             "linked file into it)" for b in bad]
            continue
        rows.append((net, prop, t))
    return rows


def _outside(folder: str, rel: str) -> str | None:
    """Why folder/rel (or its .gz) is outside folder, None when inside or missing."""
    reason = outside_reason(folder, rel)
    if reason:
        return reason
    found = _find(folder, rel)
    return outside_reason(folder, rel, found) if found else None


def _structural_counts(text: str, path: str) -> tuple[int, int]:
    """(n_x, n_y) declared in a VNN-LIB text; InputError if malformed."""
    depth = 0
    body = re.sub(r";[^\n]*", "", text)
    for pos, ch in enumerate(body):
        depth += ch == "("
        depth -= ch == ")"
        if depth < 0:
            raise InputError("unbalanced ')'", file=path, where=f"char {pos}", fix="fix the file")
    if depth:
        raise InputError("unbalanced '('", file=path, fix="fix the file")
    decl = {"X": set(), "Y": set()}
    for kind, idx in _DECL.findall(body):
        decl[kind].add(int(idx))
    for kind, got in decl.items():
        if got != set(range(len(got))) or not got:
            raise InputError(f"{kind}_i not declared as {kind}_0..{kind}_{len(got) - 1}",
                             file=path, fix="declare every variable")
    if "(assert" not in body:
        raise InputError("no assert", file=path, fix="a property needs assertions")
    return len(decl["X"]), len(decl["Y"])


def _property_parser():
    """checker's VNN-LIB reader ``read_vnnlib(path) -> Spec`` if this build has it, else None."""
    try:
        from checker.io.vnnlib import read_vnnlib
    except ImportError:
        return None
    return read_vnnlib


def _check_networks(folder: str, rows, rep: CheckReport) -> dict[str, tuple[int, int]]:
    """Load each distinct network; (n_inputs, n_outputs) per listed name."""
    import onnx

    from checker.io.onnx_graph import load_network
    sizes: dict[str, tuple[int, int]] = {}
    for rel in sorted({r[0] for r in rows}):
        path = _find(folder, rel)
        if path is None:
            rep.problems.append(f"{os.path.join(folder, rel)}: network missing (nor .gz)")
            continue
        try:
            net = load_network(path)
            if path.endswith(".gz"):
                with gzip.open(path, "rb") as fh:
                    proto = onnx.load_from_string(fh.read())
            else:
                proto = onnx.load(path)
            onnx.checker.check_model(proto)
            sizes[rel] = (net.n_inputs, net.n_outputs)
        except Exception as exc:   # checker/onnx errors: report, keep checking
            msg = exc.one_line() if hasattr(exc, "one_line") else str(exc).splitlines()[0]
            rep.problems.append(f"{path}: network does not load: {msg}")
    rep.n_networks = len(sizes)
    return sizes


def _check_properties(folder: str, rows, sizes, rep: CheckReport) -> None:
    """Parse each listed property and compare its variables with its network."""
    parser = _property_parser()
    rep.parser = "checker.io.vnnlib" if parser else "structural"
    seen: set[tuple[str, str]] = set()
    for net_rel, prop_rel, _ in rows:
        if (net_rel, prop_rel) in seen:
            continue
        seen.add((net_rel, prop_rel))
        path = _find(folder, prop_rel)
        if path is None:
            rep.problems.append(f"{os.path.join(folder, prop_rel)}: property missing (nor .gz)")
            continue
        want = sizes.get(net_rel)
        try:
            if parser is not None and want is not None:
                spec = parser(path)
                got = (spec.n_x, spec.n_y)
            else:
                got = _structural_counts(_read_text(path), path)
        except Exception as exc:   # any parser's InputError: report it
            msg = exc.one_line() if hasattr(exc, "one_line") else str(exc).splitlines()[0]
            rep.problems.append(f"{path}: does not parse: {msg}")
            continue
        rep.n_properties += 1
        if want is not None and tuple(got) != tuple(want):
            rep.problems.append(f"{path}: declares {got[0]} inputs / {got[1]} outputs, network "
                                f"{net_rel} has {want[0]} / {want[1]}")


def _check_portability(folder: str, rows, sizes, rep: CheckReport) -> None:
    """Reader conventions (``vnngen.portability``) of every listed network and property."""
    import numpy as np
    import onnx

    from vnngen import portability as port
    from vnngen.network import run_onnx
    bad: list[str] = []
    for rel in sorted({r[0] for r in rows}):
        path = _find(folder, rel)
        if path is None or rel not in sizes:
            continue
        try:
            if path.endswith(".gz"):
                with gzip.open(path, "rb") as fh:
                    model = onnx.load_from_string(fh.read())
            else:
                model = onnx.load(path)
        except Exception:   # reported by _check_networks already
            continue
        probs = port.network_problems(model)
        if not probs:
            x = np.random.default_rng(0).uniform(-0.5, 0.5, (4, sizes[rel][0]))
            x = x.astype(np.float32).astype(float)
            diff = float(np.max(np.abs(port.chain_outputs(model, x) - run_onnx(model, x))))
            if not diff <= 1e-4:
                probs = [f"the chain as nnenum reads it differs from onnxruntime by {diff:.3g}"]
        bad += [f"{path}: {p}" for p in probs]
    for net_rel, prop_rel in sorted({(r[0], r[1]) for r in rows}):
        path, want = _find(folder, prop_rel), sizes.get(net_rel)
        if path is None or want is None:
            continue
        text = port.read_property_text(path)
        if "vnnlib-version" in text:      # VNN-LIB 2.0: for 2.0 readers; the 1.0 rules do not apply
            continue
        probs = port.property_problems(text, want[0], want[1], prop_rel)
        bad += [f"{path}: {p}" for p in probs]
    rep.portability = list(dict.fromkeys(bad))


def _check_twins(folder: str, twins: list[str], require_portable: bool) -> CheckReport:
    """A submission folder's VNN-LIB 1.0 / 2.0 twins (DIR/1.0, DIR/2.0), checked one by one."""
    rep = CheckReport(folder=folder)
    for v in twins:
        sub = check_benchmark(os.path.join(folder, v), require_portable)
        rep.n_instances += sub.n_instances
        rep.n_pool += sub.n_pool
        rep.n_networks += sub.n_networks
        rep.n_properties += sub.n_properties
        rep.timeout_sum_s = max(rep.timeout_sum_s, sub.timeout_sum_s)   # each twin is one run
        rep.parser = sub.parser
        rep.problems += sub.problems
        rep.portability += sub.portability
    return rep


def check_benchmark(folder: str, require_portable: bool = False) -> CheckReport:
    """Validate a benchmark folder; InputError only if it is not a folder at all."""
    if not os.path.isdir(folder):
        raise InputError("not a folder", file=folder, fix="pass the DIR of `vnngen export`")
    twins = [v for v in ("1.0", "2.0") if os.path.isfile(os.path.join(folder, v, "instances.csv"))]
    if twins and not os.path.isfile(os.path.join(folder, "instances.csv")):
        return _check_twins(folder, twins, require_portable)
    rep = CheckReport(folder=folder)
    inst = os.path.join(folder, "instances.csv")
    if not os.path.isfile(inst):
        rep.problems.append(f"{inst}: missing")
        return rep
    rows = _read_csv(inst, rep)
    rep.n_instances = len(rows)
    rep.timeout_sum_s = sum(r[2] for r in rows)
    if rep.timeout_sum_s > BUDGET_S:
        rep.problems.append(f"{inst}: timeouts sum to {rep.timeout_sum_s:g} s > {BUDGET_S:g} s")
    if not rows:
        rep.problems.append(f"{inst}: no instances")
    for name in ("README.md", "generate_properties.py"):
        # a VNN-LIB 1.0 / 2.0 twin (DIR/1.0, DIR/2.0) shares the parent's README and generator
        if not any(os.path.isfile(os.path.join(d, name)) for d in (folder, os.path.join(
                folder, os.pardir))):
            rep.problems.append(f"{os.path.join(folder, name)}: missing")
    pool_path = os.path.join(folder, "pool.csv")
    pool = _read_csv(pool_path, rep) if os.path.isfile(pool_path) else []
    rep.n_pool = len(pool)
    listed = list(dict.fromkeys(rows + pool))
    sizes = _check_networks(folder, listed, rep)
    _check_properties(folder, listed, sizes, rep)
    _check_portability(folder, listed, sizes, rep)
    if require_portable:
        rep.problems += [f"not tool-portable: {p}" for p in rep.portability]
    return rep
