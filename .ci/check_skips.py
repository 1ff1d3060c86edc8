"""Compare the tests a pytest run skipped (its JUnit XML) with tests/expected_skips.txt; exit 1 on a difference.

    python .ci/check_skips.py JUNIT.xml tests/expected_skips.txt

The expected list holds the node ids (`tests/test_x.py::test_y[param]`) that skip in CI's layout, with
../shared beside the clone, one a line, `#` comments allowed. A test that skips and is not listed fails
the check (a new skip is a test that stopped running), and so does a listed one that ran (the list is out
of date). Without ../shared, the skips whose reason names ../shared are expected too, and said so.
"""
from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path


def skipped(junit: Path) -> dict[str, str]:
    """node id -> skip reason, for every skipped test case of a pytest JUnit XML file."""
    out = {}
    for case in ET.parse(junit).iter("testcase"):
        skip = case.find("skipped")
        if skip is None:
            continue
        path = case.get("classname", "").split(".")
        # classname is the module path with dots (tests.test_x) and any test class after it
        mod = [p for p in path if not p[:1].isupper()]
        cls = [p for p in path if p[:1].isupper()]
        node = "/".join(mod) + ".py::" + "::".join(cls + [case.get("name", "")])
        out[node] = (skip.get("message") or "").strip()
    return out


def expected(listing: Path) -> set[str]:
    return {line.split("#")[0].strip() for line in listing.read_text().splitlines()} - {""}


def main(junit: str, listing: str) -> int:
    got, want = skipped(Path(junit)), expected(Path(listing))
    shared = (Path(listing).resolve().parent.parent.parent / "shared").is_dir()
    extra = {n: r for n, r in got.items() if n not in want}
    if not shared:
        allowed = {n for n, r in extra.items() if "shared" in r}
        if allowed:
            print(f"check_skips: ../shared is not beside the clone: {len(allowed)} tests that need it skipped")
        extra = {n: r for n, r in extra.items() if n not in allowed}
    gone = sorted(want - set(got))
    for n, r in sorted(extra.items()):
        print(f"check_skips: a skip not in {listing}: {n}: {r}")
    for n in gone:
        print(f"check_skips: {n} is listed in {listing} but did not skip (remove it from the list)")
    print(f"check_skips: {len(got)} skipped, {len(want)} expected" + ("" if extra or gone else ": as expected"))
    return 1 if extra or gone else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
