"""Bounded reading of a mission or profile file: YAML text in, plain data out, in bounded time and memory.

Refused, each as one Problem naming where and the fix (ARCHITECTURE.md "Mission files: what validate refuses"):
files that are not regular files or exceed MAX_FILE_BYTES (at most MAX_FILE_BYTES + 1 bytes are ever read), bytes
that are not UTF-8, nesting deeper than MAX_DEPTH, YAML aliases and merge keys (an alias can expand a small file
exponentially, "billion laughs"), duplicate keys at any level (YAML's last-wins would hide one silently), and
numbers that are not finite or beyond MAX_ABS_NUMBER (only field.sensing_range_m may be .inf, "unlimited").
"""
from __future__ import annotations

import math
import os
import stat

import yaml

from .errors import MissionError, Problem

# 254 vehicles written one per line in flow style take ~30 KB; building the data costs ~10 µs a byte (libyaml
# parses, the constructor is Python), so the slowest 64 KiB file reads in 0.5-0.7 s (sim/bench/mission_corpus.py).
MAX_FILE_BYTES = 64 * 1024
MAX_DEPTH = 16               # the deepest shipped key, vehicles[i].path.waypoints_m[k][0], is at depth 5
MAX_ABS_NUMBER = 1.0e6       # no mission quantity comes near: lengths <= 20 km, rates <= 1 kHz, duration <= 1 day
INF_ALLOWED = {("field", "sensing_range_m")}   # .inf means "unlimited" there (schema.FieldSettings)


class _Refusal(Exception):
    def __init__(self, where: str, message: str):
        super().__init__(message)
        self.where, self.message = where, message


def _line(node_or_event) -> int:
    return node_or_event.start_mark.line + 1


# libyaml's parser when present (5x faster than PyYAML's own); the constructor (our checks) is Python either way.
_BASE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _BoundedLoader(_BASE_LOADER):
    """A safe loader with duplicate-key detection and readable value errors; `_prescan` has already refused
    aliases and deep nesting, so composition (recursive, in C with libyaml) is shallow and alias-free."""

    def construct_object(self, node, deep=False):
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, OverflowError) as exc:   # e.g. a date 2001-13-45, an integer of 5000 digits
            shown = repr(node.value)[:40] if isinstance(node, yaml.ScalarNode) else "the value"
            raise _Refusal(f"line {_line(node)}", f"cannot read {shown} ({str(exc).splitlines()[0][:80]}). Fix: "
                           "give a plain number or a quoted string") from None

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise _Refusal(f"line {_line(key_node)}", "YAML merge key << is not accepted. Fix: write the "
                                   "keys out in full")
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    raise _Refusal(f"line {_line(key_node)}", "a key must be a plain name. Fix: use a key such "
                                   "as name:, path: or vehicles:") from None
                if first is not None:
                    raise _Refusal(f"line {_line(key_node)}", f"duplicate key {key!r} (first at line {first}, again "
                                   f"at line {_line(key_node)}; YAML would keep only the last, silently). Fix: keep "
                                   "one of them")
                seen[key] = _line(key_node)
        return super().construct_mapping(node, deep=deep)


def read_text(path) -> str:
    """The file's text: a regular file of at most MAX_FILE_BYTES, UTF-8. Never blocks on a FIFO or reads a device."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise _Refusal("(file)", f"cannot read: {exc.strerror}. Fix: check the path") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise _Refusal("(file)", "not a regular file (a device, FIFO, socket or folder). Fix: give the path "
                           "of a mission .yaml file")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise _Refusal("(file)", f"cannot read: {exc.strerror}. Fix: check the path") from None
    finally:
        os.close(fd)
    if len(data) > MAX_FILE_BYTES:
        raise _Refusal("(file)", f"larger than {MAX_FILE_BYTES // 1024} KiB (a mission of 254 aircraft takes about "
                       "30 KiB). Fix: give a mission file, not another file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise _Refusal(f"line {line}", f"byte {exc.start} (0x{data[exc.start]:02x}) is not UTF-8 text. Fix: save "
                       "the file as UTF-8") from None


def _prescan(text: str) -> None:
    """One pass over the parser's events, before anything is built: aliases and nesting deeper than MAX_DEPTH."""
    depth = 0
    for event in yaml.parse(text, Loader=_BASE_LOADER):
        if isinstance(event, yaml.AliasEvent):
            raise _Refusal(f"line {_line(event)}", f"YAML alias *{event.anchor} (aliases can expand a small file "
                           "without bound, and are not accepted). Fix: write the value out in full")
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise _Refusal(f"line {_line(event)}", f"nested deeper than {MAX_DEPTH} levels. Fix: a mission is "
                               "at most a few levels deep; check the brackets and indentation")
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def parse_yaml(text: str):
    """YAML text → plain data with the loader's limits; then the number check."""
    _prescan(text)
    loader = _BoundedLoader(text)
    try:
        data = loader.get_single_data()
    finally:
        loader.dispose()
    _check_numbers(data, ())
    return data


def load_yaml_file(path):
    """read_text + parse_yaml; every refusal and YAML syntax error as MissionError naming the file."""
    source = str(path)
    try:
        return parse_yaml(read_text(path))
    except _Refusal as exc:
        raise MissionError(source, [Problem("error", exc.where, exc.message)]) from None
    except yaml.YAMLError as exc:
        raise MissionError(source, [_yaml_problem(exc)]) from None


def _yaml_problem(exc: yaml.YAMLError) -> Problem:
    mark = getattr(exc, "problem_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "(file)"
    what = getattr(exc, "problem", None) or getattr(exc, "reason", None) or str(exc).splitlines()[0]
    return Problem("error", where, f"not valid YAML ({what}). Fix: check indentation and brackets")


def _numbers_suspect(data) -> bool:
    """Fast pass without field paths: any number the check below could refuse?"""
    stack = [data]
    while stack:
        value = stack.pop()
        if isinstance(value, dict):
            stack.extend(value.values())
        elif isinstance(value, list):
            stack.extend(value)
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and \
                not (-MAX_ABS_NUMBER <= value <= MAX_ABS_NUMBER):      # nan fails both comparisons
            return True
    return False


def _check_numbers(data, loc: tuple) -> None:
    """Non-finite or absurd numbers anywhere, refused with their field path (iterative: depth is bounded anyway)."""
    if not _numbers_suspect(data):
        return
    stack = [(data, loc)]
    while stack:
        value, here = stack.pop()
        if isinstance(value, dict):
            stack.extend((v, here + (k,)) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, here + (i,)) for i, v in enumerate(value))
        elif isinstance(value, bool):
            continue
        elif isinstance(value, (int, float)):
            if value == math.inf and tuple(k for k in here if isinstance(k, str)) in INF_ALLOWED:
                continue
            if isinstance(value, float) and not math.isfinite(value):
                raise _Refusal(field_path(here), f"must be a finite number (got {value!r}). Fix: give a number")
            if abs(value) > MAX_ABS_NUMBER:
                big_int = isinstance(value, int) and value.bit_length() > 1000
                shown = "an integer of over 300 digits" if big_int else f"{float(value):.3g}"
                raise _Refusal(field_path(here), f"{shown} is beyond any physical value of a mission (|x| <= "
                               f"{MAX_ABS_NUMBER:g}). Fix: give the value in the unit the key names")


def field_path(loc: tuple) -> str:
    """('vehicles', 2, 'start') -> 'vehicles[2].start'."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out or "(top level)"
