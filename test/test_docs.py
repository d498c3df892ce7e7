"""The documentation generated from code is current, and the README's commands exist."""
import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _load_generator():
    spec = importlib.util.spec_from_file_location('gen_parameters_doc',
                                                  ROOT / 'scripts' / 'gen_parameters_doc.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_parameters_doc_is_generated_from_the_specs():
    gen = _load_generator()
    want = gen.render()
    have = (ROOT / 'docs' / 'parameters.md').read_text(encoding='utf-8')
    assert have == want, 'docs/parameters.md is stale: run scripts/gen_parameters_doc.py'
    # every declared parameter appears in the page
    for _exe, _note, specs in gen.node_specs():
        for s in specs:
            assert f'`{s.name}`' in have


def test_readme_commands_and_ci_agree():
    readme = (ROOT / 'README.md').read_text(encoding='utf-8')
    assert 'bash scripts/fly.sh' in readme and 'bash scripts/test.sh' in readme
    ci = (ROOT / '.ci' / 'run').read_text(encoding='utf-8')
    assert re.search(r'^bash scripts/test\.sh\b', ci, re.M), '.ci/run must run the README test command'
    for f in ('scripts/fly.sh', 'scripts/test.sh', 'scripts/setup.sh'):
        assert (ROOT / f).is_file()
