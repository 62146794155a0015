"""Every float comparison with a tolerance in tests/*.py says what it covers: ``# tol[any-x86]: why``
(holds on any x86-64 CPU, Intel or AMD, AVX2 or AVX-512, any BLAS thread count) or
``# tol[same-machine]: why`` (holds only for the same binary on the same machine). See
docs/testing.md, "Float tolerances: what each covers"."""

from __future__ import annotations

import io
import re
import tokenize
from dataclasses import dataclass
from pathlib import Path

TESTS = Path(__file__).resolve().parent

# A tolerance site: matched in code only (comments and strings are blanked out first).
SITE = re.compile(
    r"allclose\s*\(|assert_close\s*\(|isclose\s*\(|approx\s*\(|\b[ar]tol\s*=(?!=)|assert_array_almost_equal"
    r"|[<>]=?\s*-?\d+(\.\d*)?[eE]-\d+"
)
TAG = re.compile(r"#\s*tol\[(any-x86|same-machine)\](\s*\(block\))?:\s*\S")
TAG_LIKE = re.compile(r"\btol\[")
CONVENTION = (
    "Every float tolerance in tests/*.py says what it covers: add `# tol[any-x86]: why` (any x86-64, "
    "Intel or AMD, AVX2 or AVX-512) or `# tol[same-machine]: why` on the line, or on the line just "
    "above the statement; `# tol[...] (block): why` above a run of asserts covers them up to the "
    "first blank line. See docs/testing.md, 'Float tolerances: what each covers'."
)


@dataclass(frozen=True)
class Site:
    line: int  # 1-based line of the match
    tag: str | None  # "any-x86", "same-machine", or None when untagged


@dataclass(frozen=True)
class Scan:
    sites: list[Site]
    malformed: list[int]  # lines with a comment that looks like a tag but does not parse


_STRINGY = {tokenize.STRING, tokenize.COMMENT}
_STRINGY |= {
    getattr(tokenize, n) for n in ("FSTRING_START", "FSTRING_MIDDLE", "FSTRING_END") if hasattr(tokenize, n)
}


def scan_source(source: str) -> Scan:
    """Every tolerance site in ``source`` and the tag that covers it (None if none does)."""
    lines = [line.rstrip("\r\n") for line in io.StringIO(source).readlines()]
    masked = [list(line) for line in lines]
    comments: dict[int, str] = {}  # line -> comment text
    statements: list[tuple[int, int]] = []  # (first line, last line) of each logical line
    first: int | None = None
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string
        if tok.type in _STRINGY:  # blank out, keeping columns (a comment never spans lines)
            (r0, c0), (r1, c1) = tok.start, tok.end
            for r in range(r0, r1 + 1):
                row = masked[r - 1]
                lo = c0 if r == r0 else 0
                hi = c1 if r == r1 else len(row)
                row[lo:hi] = " " * (hi - lo)
        if tok.type in (tokenize.NL, tokenize.COMMENT, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER):
            continue
        if tok.type == tokenize.NEWLINE:
            if first is not None:
                statements.append((first, tok.start[0]))
            first = None
        elif first is None:
            first = tok.start[0]
    code = ["".join(row) for row in masked]

    def tag_in(line: int) -> str | None:
        m = TAG.search(comments.get(line, ""))
        return m.group(1) if m else None

    def comment_only(line: int) -> bool:
        return 1 <= line <= len(lines) and lines[line - 1].lstrip().startswith("#")

    # Block tags: cover every line after the tag up to the first blank line.
    block: dict[int, str] = {}
    for line, text in comments.items():
        m = TAG.search(text)
        if m and m.group(2) and comment_only(line):
            r = line + 1
            while r <= len(lines) and lines[r - 1].strip():
                block[r] = m.group(1)
                r += 1

    def covering(first_line: int, last_line: int) -> str | None:
        for r in range(first_line, last_line + 1):  # on the statement's own lines
            if tag := tag_in(r):
                return tag
        r = first_line - 1  # in the run of comment lines directly above it
        while comment_only(r):
            if tag := tag_in(r):
                return tag
            r -= 1
        return block.get(first_line)

    span = {r: st for st in statements for r in range(st[0], st[1] + 1)}
    sites = [
        Site(r, covering(*span.get(r, (r, r)))) for r, text in enumerate(code, start=1) if SITE.search(text)
    ]
    malformed = sorted(r for r, text in comments.items() if TAG_LIKE.search(text) and not TAG.search(text))
    return Scan(sites, malformed)


def _files() -> list[Path]:
    return sorted(p for p in TESTS.glob("*.py") if p.name != Path(__file__).name)


def test_every_float_tolerance_says_what_it_covers():
    untagged, malformed, tagged = [], [], []
    for path in _files():
        scan = scan_source(path.read_text())
        untagged += [f"tests/{path.name}:{s.line}" for s in scan.sites if s.tag is None]
        tagged += [s for s in scan.sites if s.tag is not None]
        malformed += [f"tests/{path.name}:{line}" for line in scan.malformed]
    want = "want `# tol[any-x86]: why` or `# tol[same-machine]: why`"
    assert not malformed, f"malformed tol tag ({want}; docs/testing.md):\n" + "\n".join(malformed)
    assert not untagged, CONVENTION + "\nuntagged:\n" + "\n".join(untagged)
    # Not vacuous: the suite has a few hundred tolerance sites; a pattern gone wrong finds none.
    assert len(tagged) > 100, f"only {len(tagged)} tagged tolerance sites found: is SITE still matching?"
    assert {s.tag for s in tagged} == {"any-x86", "same-machine"}


def _tags(source: str) -> list[tuple[int, str | None]]:
    return [(s.line, s.tag) for s in scan_source(source).sites]


def test_untagged_site_is_found():
    assert _tags("import numpy as np\nassert np.allclose(a, b)\n") == [(2, None)]
    assert _tags("assert err < 1e-6\n") == [(1, None)]
    assert _tags("assert err <= 2.5E-3\n") == [(1, None)]
    assert _tags("np.testing.assert_allclose(a, b, atol=0.1)\n") == [(1, None)]
    assert _tags("assert x == pytest.approx(1.0)\n") == [(1, None)]


def test_same_line_tag():
    assert _tags("assert err < 1e-6  # tol[any-x86]: float64 round-off\n") == [(1, "any-x86")]
    assert _tags("assert a == b or err < 1e-9  # tol[same-machine]: one process, bit-identical\n") == [
        (1, "same-machine")
    ]


def test_tag_above_a_multi_line_statement():
    src = (
        "# tol[any-x86]: IK reaches within 1 mm\n"
        "np.testing.assert_allclose(\n"
        "    fk(q),\n"
        "    target,\n"
        "    atol=1e-3,\n"
        ")\n"
    )
    assert _tags(src) == [(2, "any-x86"), (5, "any-x86")]
    # A tag inside the statement counts too, and a plain comment between tag and statement is fine.
    assert _tags("assert np.allclose(\n    a, b, atol=1e-3  # tol[any-x86]: 1 mm\n)\n") == [
        (1, "any-x86"),
        (2, "any-x86"),
    ]
    assert _tags("# tol[same-machine]: bit-identical\n# second comment\nassert err < 1e-12\n") == [
        (3, "same-machine")
    ]


def test_tag_two_statements_up_does_not_count():
    src = "# tol[any-x86]: 1 mm\nassert err < 1e-3\nassert other < 1e-3\n"
    assert _tags(src) == [(2, "any-x86"), (3, None)]


def test_block_tag_ends_at_blank_line():
    src = (
        "def f():\n"
        "    # tol[any-x86] (block): float32 round-off of a 41-d feature\n"
        "    assert np.allclose(a, b, atol=1e-5)\n"
        "    assert err < 1e-5\n"
        "\n"
        "    assert np.allclose(c, d)\n"
    )
    assert _tags(src) == [(3, "any-x86"), (4, "any-x86"), (6, None)]


def test_strings_and_comments_are_not_sites():
    src = '"""Uses np.allclose(a, b) with atol=1e-6."""\nx = "err < 1e-6"  # allclose( here too\n'
    assert _tags(src) == []


def test_malformed_tag_is_reported():
    assert scan_source("assert err < 1e-6  # tol[anyx86]: typo\n").malformed == [1]
    assert scan_source("assert err < 1e-6  # tol[any-x86] no colon\n").malformed == [1]
