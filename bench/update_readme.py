"""Regenerate README.md's benchmark summary from bench/results/*.json.

The bench scripts do this themselves whenever they update their section of
BENCHMARKS.md (bench/common.py: update_section -> update_readme); run this after
editing the summary's code or restoring a results file by hand.

Usage: .venv/bin/python bench/update_readme.py [--check]
  --check: change nothing; exit 1 if README.md's summary is not what the results give.
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (README_MD, README_SECTION, markers,  # noqa: E402
                    render_readme_summary, update_readme)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--check', action='store_true', help='only check, exit 1 if stale')
    a = ap.parse_args(argv)
    if a.check:
        begin, end = markers(README_SECTION)
        text = README_MD.read_text(encoding='utf-8')
        have = text[text.index(begin) + len(begin):text.index(end)].strip()
        if have != render_readme_summary().strip():
            print('README.md benchmark summary is stale: run bench/update_readme.py',
                  file=sys.stderr)
            return 1
        return 0
    print(f'wrote {update_readme()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
