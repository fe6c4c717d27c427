"""Regenerates hardware/cf_toc.tsv, the simulated Crazyflie's log and parameter TOCs, from a
checkout of Bitcraze's crazyflie-firmware (a developer's tool; nothing imports it).

    pip install kconfiglib        # the firmware's Kconfig, evaluated as the build does
    python -m hardware.cf_toc_extract /path/to/crazyflie-firmware [COMMIT] > hardware/cf_toc.tsv

(COMMIT names the firmware commit in the header when the directory is not a git checkout.)

What a Crazyflie 2.1 on that firmware declares: the build's configuration is
configs/cf2_defconfig over the Kconfig defaults; the compiled files are those the Kbuild
files select under it (`obj-y`, `obj-$(CONFIG_…)`); inside each file, `#if`/`#ifdef` on
CONFIG_ symbols are honoured. From the LOG_GROUP_START/LOG_ADD… and PARAM_GROUP_START/
PARAM_ADD… declarations it takes facts only: group, name, type, flags (core, read-only,
persistent) and, where the variable's initialiser in the same file is a plain number, the
default. Groups are listed in link order (the Kbuild order), as the firmware's TOC is.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

LOG_TYPES = {"LOG_UINT8": "uint8", "LOG_UINT16": "uint16", "LOG_UINT32": "uint32",
             "LOG_INT8": "int8", "LOG_INT16": "int16", "LOG_INT32": "int32",
             "LOG_FLOAT": "float", "LOG_FP16": "fp16"}
PARAM_TYPES = {"PARAM_UINT8": "uint8", "PARAM_INT8": "int8", "PARAM_UINT16": "uint16",
               "PARAM_INT16": "int16", "PARAM_UINT32": "uint32", "PARAM_INT32": "int32",
               "PARAM_FLOAT": "float"}
# Each declaring macro: (kind, index of the type argument or a fixed type, extra flag).
MACROS = {
    "LOG_ADD": ("log", 0, ""), "LOG_ADD_CORE": ("log", 0, "core"),
    "LOG_ADD_BY_FUNCTION": ("log", 0, ""), "LOG_ADD_DEBUG": ("log", 0, ""),
    "STATS_CNT_RATE_LOG_ADD": ("log", "float", ""),
    "PARAM_ADD": ("param", 0, ""), "PARAM_ADD_CORE": ("param", 0, "core"),
    "PARAM_ADD_WITH_CALLBACK": ("param", 0, ""),
    "PARAM_ADD_CORE_WITH_CALLBACK": ("param", 0, "core"), "PARAM_ADD_FULL": ("param", 0, ""),
}
# STATS_CNT_RATE_LOG_ADD_DEBUG and LOG_ADD_DEBUG depend on CONFIG_DEBUG_LOG_ENABLE (see
# statsCnt.h, log.h); handled in _declarations.
TOKEN = re.compile(r"\b(LOG_GROUP_START|PARAM_GROUP_START|LOG_GROUP_STOP|PARAM_GROUP_STOP|"
                   + "|".join(sorted(MACROS, key=len, reverse=True))
                   + r"|STATS_CNT_RATE_LOG_ADD_DEBUG)\s*\(")
NUMBER = r"[-+]?(?:0x[0-9a-fA-F]+|\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)[fFuUlL]*"


def kconfig(root: Path) -> dict[str, str]:
    import kconfiglib

    os.environ["srctree"] = str(root)
    cwd = os.getcwd()
    os.chdir(root)
    try:
        k = kconfiglib.Kconfig("Kconfig", warn=False)
        k.load_config("configs/cf2_defconfig")
        return {f"CONFIG_{n}": s.str_value for n, s in k.syms.items()}
    finally:
        os.chdir(cwd)


def compiled_files(root: Path, cfg: dict[str, str]) -> list[Path]:
    """The .c files the Kbuild tree under src/ compiles with this configuration."""
    out: list[Path] = []

    def walk(d: Path) -> None:
        kb = d / "Kbuild"
        if not kb.exists():
            return
        text = kb.read_text().replace("\\\n", " ")
        for line in text.splitlines():
            m = re.match(r"\s*obj-(y|\$\((CONFIG_\w+)\))\s*\+?=\s*(.*)", line)
            if not m or (m.group(2) and cfg.get(m.group(2)) != "y"):
                continue
            for item in m.group(3).split("#")[0].split():
                if item.endswith("/"):
                    walk(d / item)
                elif item.endswith(".o"):
                    for ext in (".c", ".vtpl"):
                        if (d / (item[:-2] + ext)).exists():
                            out.append(d / (item[:-2] + ext))
    walk(root / "src")
    return out


def _eval_condition(expr: str, cfg: dict[str, str]) -> bool:
    def val(name: str) -> str:
        v = cfg.get(name, "")
        return "1" if v == "y" else (v if re.fullmatch(r"-?\d+", v or "x") else "0")
    e = re.sub(r"defined\s*\(\s*(\w+)\s*\)|defined\s+(\w+)",
               lambda m: "1" if cfg.get(m.group(1) or m.group(2), "n") not in ("n", "") else "0",
               expr)
    e = re.sub(r"\b[A-Za-z_]\w*\b", lambda m: val(m.group(0)), e)
    e = e.replace("&&", " and ").replace("||", " or ")
    e = re.sub(r"!(?!=)", " not ", e)
    try:
        return bool(eval(e, {"__builtins__": {}}))  # digits and operators only by now
    except Exception:
        return True


def preprocess(text: str, cfg: dict[str, str]) -> str:
    """Comments removed and the lines of inactive #if branches blanked."""
    text = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    text = re.sub(r"//[^\n]*", "", text)
    text = text.replace("\\\n", " ")
    out, stack = [], []  # stack: (this branch active, some branch taken, parent active)
    for line in text.splitlines():
        s = line.strip()
        m = re.match(r"#\s*(ifdef|ifndef|if|elif|else|endif)\b(.*)", s)
        active = all(a for a, _, _ in stack)
        if m:
            d, arg = m.group(1), m.group(2).strip()
            if d in ("ifdef", "ifndef", "if"):
                if d == "if":
                    c = _eval_condition(arg, cfg)
                else:
                    c = cfg.get(arg.split()[0], "n") not in ("n", "")
                    c = c if d == "ifdef" else not c
                stack.append((c, c, active))
            elif d == "elif" and stack:
                _, taken, parent = stack.pop()
                c = not taken and _eval_condition(arg, cfg)
                stack.append((c, taken or c, parent))
            elif d == "else" and stack:
                _, taken, parent = stack.pop()
                stack.append((not taken, True, parent))
            elif d == "endif" and stack:
                stack.pop()
            out.append("")
            continue
        out.append(line if active else "")
    return "\n".join(out)


def _args(text: str, start: int) -> tuple[list[str], int]:
    depth, cur, args, i = 1, "", [], start
    while i < len(text) and depth:
        ch = text[i]
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
            if depth == 0:
                break
        if ch == "," and depth == 1:
            args.append(cur.strip())
            cur = ""
        else:
            cur += ch
        i += 1
    args.append(cur.strip())
    return args, i


def _type(expr: str, table: dict[str, str]) -> tuple[str, set[str]]:
    parts = {p.strip() for p in expr.replace("(", " ").replace(")", " ").split("|")}
    base = [table[p] for p in parts if p in table]
    flags = set()
    if "PARAM_RONLY" in parts:
        flags.add("ronly")
    if "PARAM_PERSISTENT" in parts:
        flags.add("persistent")
    if "PARAM_CORE" in parts or "LOG_CORE" in parts:
        flags.add("core")
    return (base[0] if base else "?"), flags


def defines(text: str) -> dict[str, str]:
    """`#define NAME number` lines (a platform's defaults, a file's own constants)."""
    return dict(re.findall(r"^\s*#\s*define\s+(\w+)\s+\(?(" + NUMBER + r")\)?\s*$", text, re.M))


def _default(text: str, address: str, macros: dict[str, str]) -> str:
    """The variable's initialiser, where it is a number or a macro naming one."""
    value = NUMBER + r"|true|false|[A-Z_][A-Z0-9_]*"
    m = re.fullmatch(r"&\s*([A-Za-z_]\w*)", address)
    if m:
        hits = re.findall(r"\b" + m.group(1) + r"\s*=\s*(" + value + r")\s*[;,]", text)
    else:
        m = re.fullmatch(r"&\s*[A-Za-z_][\w\[\]]*(?:\.|->)(\w+)", address)
        hits = re.findall(r"\.\s*" + m.group(1) + r"\s*=\s*(" + value + r")\s*[,}\n]",
                          text) if m else []
    hits = [macros.get(h, h) for h in hits]
    if len(set(hits)) != 1 or re.fullmatch(r"[A-Z_][A-Z0-9_]*", hits[0]):
        return ""
    v = hits[0].lower().rstrip("ful")
    if v in ("true", "false"):
        return "1" if v == "true" else "0"
    try:
        f = float(int(v, 16)) if v.startswith(("0x", "-0x")) else float(v)
    except ValueError:
        return ""
    return repr(int(f)) if f == int(f) and "." not in v and "e" not in v else repr(f)


def _declarations(path: Path, cfg: dict[str, str], platform: dict[str, str]):
    raw = path.read_text(errors="replace")
    macros = {**platform, **defines(raw)}
    text = preprocess(raw, cfg)
    group = {"log": None, "param": None}
    debug_logs = cfg.get("CONFIG_DEBUG_LOG_ENABLE") == "y"
    for m in TOKEN.finditer(text):
        macro = m.group(1)
        args, _ = _args(text, m.end())
        if macro.endswith("GROUP_START"):
            group["log" if macro.startswith("LOG") else "param"] = args[0]
            continue
        if macro.endswith("GROUP_STOP"):
            group["log" if macro.startswith("LOG") else "param"] = None
            continue
        if macro == "STATS_CNT_RATE_LOG_ADD_DEBUG":
            if not debug_logs:
                continue
            macro = "STATS_CNT_RATE_LOG_ADD"
        if macro == "LOG_ADD_DEBUG" and debug_logs:  # log.h: empty when debug logs are on
            continue
        kind, tsel, flag = MACROS[macro]
        g = group[kind]
        if g is None:  # a macro's own definition or use outside a group
            continue
        if isinstance(tsel, str):
            ctype, flags, name, addr = tsel, set(), args[0], args[1] if len(args) > 1 else ""
        else:
            ctype, flags = _type(args[0], LOG_TYPES if kind == "log" else PARAM_TYPES)
            name, addr = args[1], args[2] if len(args) > 2 else ""
        if flag:
            flags.add(flag)
        if ctype == "?" or not re.fullmatch(r"\S+", name):
            print(f"skipped {path}: {macro}({', '.join(args)})", file=sys.stderr)
            continue
        default = _default(text, addr, macros)
        if default and ctype not in ("float", "fp16"):
            default = str(int(float(default)))
        yield kind, g, name, ctype, ",".join(sorted(flags)), default


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (1, 2):
        print(__doc__, file=sys.stderr)
        return 2
    root = Path(argv[0]).resolve()
    cfg = kconfig(root)
    commit = argv[1] if len(argv) > 1 else subprocess.run(
        ["git", "-C", str(root), "rev-parse", "HEAD"], text=True,
        capture_output=True).stdout.strip()
    inc = root / "src" / "platform" / "interface"
    platform = {**defines((inc / "platform_defaults.h").read_text()),
                **defines((inc / "platform_defaults_cf2.h").read_text())}
    rows, seen = [], set()
    for f in compiled_files(root, cfg):
        for row in _declarations(f, cfg, platform):
            if row[:3] not in seen:
                seen.add(row[:3])
                rows.append(row)
    print(f"# crazyflie-firmware {commit or '(commit unknown)'}, configs/cf2_defconfig; "
          f"{sum(r[0] == 'log' for r in rows)} log variables, "
          f"{sum(r[0] == 'param' for r in rows)} parameters.")
    print("# Generated by `python -m hardware.cf_toc_extract FIRMWARE_DIR`: facts only "
          "(names, types, flags, simple defaults). Do not edit by hand.")
    print("# kind\tgroup\tname\ttype\tflags\tdefault")
    for r in rows:
        print("\t".join(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
