"""The docs agree with what they describe: docs/parameters.md is generated from the specs,
README's commands and CI agree (no re-runs), its topic table matches the nodes, its
benchmark summary and BENCHMARKS.md match bench/results/*.json, and no tracked file
names a path of a development machine."""
import importlib.util
import re
import subprocess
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
    commands = [line.strip() for line in ci.splitlines()
                if line.strip() and not line.lstrip().startswith('#')
                and not re.match(r'(set|cd) ', line.strip())]
    assert len(commands) == 1 and commands[0].startswith('bash scripts/test.sh'), \
        f'.ci/run must run the README test command and nothing else: {commands}'
    # the README states .ci/run's command as it is, and that nothing is re-run
    assert f'`{commands[0]}`' in readme, f'README does not name .ci/run\'s `{commands[0]}`'
    assert 'never retried' in readme
    for f in ('scripts/fly.sh', 'scripts/test.sh', 'scripts/setup.sh'):
        assert (ROOT / f).is_file()


def test_no_test_is_rerun():
    """README: a failing test fails CI the first time. No re-run option or plugin."""
    for f in ('.ci/run', 'scripts/test.sh', 'setup.cfg', 'setup.py', 'constraints.txt',
              'test/conftest.py'):
        text = (ROOT / f).read_text(encoding='utf-8')
        for word in ('--reruns', 'rerunfailures', 'reruns ='):
            assert word not in text, f'{f} mentions {word}'


# ---------------------------------------------------------------------------
# README's topic table against the nodes' code
# ---------------------------------------------------------------------------
# The table is hand-written (it explains frames and roles), so this test reads the
# nodes' create_publisher / create_subscription / create_service calls with ast and
# resolves their QoS arguments through quad_ros.qos (imports rclpy): a QoS, type,
# publisher or subscriber that changes in the code and not in the README fails here.

NODE_SOURCES = {'dynamics_node': 'quad_sim/node.py', 'planner': 'quad_planner/node.py',
                'controller': 'quad_control/node.py',
                'recorder': 'quad_record/recorder_node.py'}


def _section(text: str, heading: str) -> str:
    i = text.index(f'\n{heading}\n')
    j = text.find('\n## ', i + 1)
    return text[i:j if j >= 0 else len(text)]


def _table_rows(section: str) -> list[list[str]]:
    """Cells of the data rows of the first markdown table in section."""
    rows = []
    for line in section.splitlines():
        if line.startswith('|'):
            cells = [c.strip() for c in line.strip().strip('|').split('|')]
            if not all(set(c) <= set('-: ') for c in cells):
                rows.append(cells)
        elif rows:
            break
    return rows[1:]          # without the header


def qos_text(profile) -> str:
    """How the README names a QoS profile: 'reliable, transient-local, keep-last 1'."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
    parts = [{ReliabilityPolicy.RELIABLE: 'reliable',
              ReliabilityPolicy.BEST_EFFORT: 'best-effort'}[profile.reliability]]
    if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
        parts.append('transient-local')
    parts.append(f'keep-last {profile.depth}' if profile.history == HistoryPolicy.KEEP_LAST
                 else 'keep-all')
    return ', '.join(parts)


def node_endpoints(path: Path) -> list[tuple[str, str, str, str]]:
    """(kind, topic, type, QoS text) of every create_publisher / create_subscription /
    create_service call in path whose topic is a literal or an imported constant
    (``ns + 'odom_ned'`` gives the relative name 'odom_ned'); kind is 'pub', 'sub'
    or 'srv' (QoS text '')."""
    import ast
    from rclpy.qos import QoSProfile
    tree = ast.parse(path.read_text(encoding='utf-8'))
    imported = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom) and n.module and not n.level:
            for a in n.names:
                imported[a.asname or a.name] = (n.module, a.name)

    def value(e):
        if isinstance(e, ast.Constant):
            return e.value
        if isinstance(e, ast.Name) and e.id in imported:
            mod, name = imported[e.id]
            m = importlib.import_module(mod)
            return getattr(m, name) if hasattr(m, name) \
                else importlib.import_module(f'{mod}.{name}')
        if isinstance(e, ast.Attribute):
            return getattr(value(e.value), e.attr)
        raise LookupError(ast.dump(e))

    def topic(e):
        if isinstance(e, ast.BinOp) and isinstance(e.op, ast.Add) \
                and isinstance(e.right, ast.Constant):
            return e.right.value.lstrip('/')          # a prefix + a relative name
        try:
            return value(e)
        except LookupError:
            return None                               # computed at run time (recorder)

    out = []
    kinds = {'create_publisher': ('pub', 2), 'create_subscription': ('sub', 3),
             'create_service': ('srv', None)}
    for n in ast.walk(tree):
        if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                and n.func.attr in kinds):
            continue
        kind, qos_pos = kinds[n.func.attr]
        name = topic(n.args[1])
        if name is None:
            continue
        mod, cls = imported[n.args[0].id]
        type_name = f"{mod.split('.')[0]}/{cls}"
        q = ''
        if qos_pos is not None:
            arg = n.args[qos_pos] if len(n.args) > qos_pos else \
                next(k.value for k in n.keywords if k.arg == 'qos_profile')
            prof = value(arg)
            q = qos_text(QoSProfile(depth=prof) if isinstance(prof, int) else prof)
        out.append((kind, name, type_name, q))
    return out


def _graph():
    """{kind: {topic: {node: {(type, qos)}}}} over NODE_SOURCES."""
    graph = {'pub': {}, 'sub': {}, 'srv': {}}
    for node, f in NODE_SOURCES.items():
        for kind, name, type_name, q in node_endpoints(ROOT / f):
            graph[kind].setdefault(name, {}).setdefault(node, set()).add((type_name, q))
    return graph


def check_topic_table(readme: str, graph) -> list[str]:
    """Disagreements between README's topic table and graph (empty: none)."""
    errors, documented = [], set()
    rows = _table_rows(_section(readme, '## Topics'))
    if len(rows) < 10:
        return [f'README topic table: only {len(rows)} rows found']
    for cells in rows:
        name_cell, type_name, pubsub, _frame, q = cells
        name = name_cell.split('`')[1]
        publisher, _, subscribers = pubsub.partition('→')
        publisher = publisher.split()[0]
        kind = 'srv' if '(service)' in name_cell else 'pub'
        documented.add((kind, name))
        if publisher in NODE_SOURCES:
            have = graph[kind].get(name, {}).get(publisher)
            if not have:
                errors.append(f'{name}: README says {publisher} offers it; its code does not')
                continue
        elif name in graph[kind]:
            errors.append(f'{name}: README says "{publisher}" publishes it, but '
                          f'{sorted(graph[kind][name])} do')
            continue
        else:           # published from outside the graph: what the subscribers ask for
            have = set().union(*graph['sub'].get(name, {}).values())
        if have != {(type_name, q)}:
            errors.append(f'{name}: README says {type_name}, QoS "{q}"; the code has '
                          f'{sorted(have)}')
        for s in re.findall(r'[a-z_]+', subscribers):
            if s in NODE_SOURCES and s not in graph['sub'].get(name, {}):
                errors.append(f'{name}: README says {s} subscribes; its code does not')
    for kind in ('pub', 'srv'):
        for name in graph[kind]:
            if (kind, name) not in documented:
                errors.append(f'{name}: offered by {sorted(graph[kind][name])}, '
                              'missing from the README topic table')
    return errors


def test_readme_topic_table_matches_the_nodes():
    graph = _graph()
    # the scan itself finds what it must (else the table check would be vacuous)
    assert graph['pub']['motor_speeds']['controller'] == {
        ('sensor_msgs/JointState', 'reliable, keep-last 1000')}
    assert graph['pub']['/clock']['dynamics_node'] == {
        ('rosgraph_msgs/Clock', 'reliable, keep-last 1000')}
    assert 'dynamics_node' in graph['sub']['motor_speeds']
    readme = (ROOT / 'README.md').read_text(encoding='utf-8')
    assert check_topic_table(readme, graph) == []
    # and the check can fail: the old "keep-last 10" of motor_speeds
    row = next(line for line in readme.splitlines() if line.startswith('| `motor_speeds`'))
    stale = readme.replace(row, row.replace('keep-last 1000', 'keep-last 10'))
    assert any(e.startswith('motor_speeds:') for e in check_topic_table(stale, graph))


def _tracked_text_files():
    r = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True, check=True)
    for name in r.stdout.decode().split('\0'):
        p = ROOT / name
        if name and p.is_file() and p.suffix in ('.py', '.md', '.sh', '.yaml', '.yml', '.cfg',
                                                  '.txt', '.xml', ''):
            yield name, p.read_text(encoding='utf-8', errors='replace')


def test_no_paths_of_a_development_machine():
    """Sources and docs cite the seed documents by title (docs/conventions.md section 6)
    and name no directory of the machine they were written on."""
    bad = re.compile('/' + 'work/|shared/' + 'seeds|/home/[a-z]')
    found = [f'{name}:{i}' for name, text in _tracked_text_files()
             for i, line in enumerate(text.splitlines(), 1) if bad.search(line)]
    assert found == []
    conv = (ROOT / 'docs' / 'conventions.md').read_text(encoding='utf-8')
    for doc in ('doc 000', 'doc 001', 'doc 002', 'doc 003', 'doc 004'):
        assert f'**{doc}**' in conv, f'{doc} (cited in the code) has no title in conventions.md'


# ---------------------------------------------------------------------------
# Benchmark figures: README.md and BENCHMARKS.md against bench/results/*.json
# ---------------------------------------------------------------------------
# README's summary table is generated (bench/common.py: render_readme_summary, run by
# every bench script that updates BENCHMARKS.md, and by bench/update_readme.py), so
# it cannot drift unless someone edits it by hand or a results file changes without
# its section: both fail here.

def _bench_common():
    spec = importlib.util.spec_from_file_location('quad_flight_bench_common',
                                                  ROOT / 'bench' / 'common.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _between(text: str, begin: str, end: str) -> str:
    i, j = text.find(begin), text.find(end)
    assert 0 <= i < j, f'missing {begin} ... {end}'
    return text[i + len(begin):j].strip()


def test_readme_benchmark_summary_is_generated_from_the_results():
    bc = _bench_common()
    readme = (ROOT / 'README.md').read_text(encoding='utf-8')
    have = _between(readme, *bc.markers(bc.README_SECTION))
    want = bc.render_readme_summary().strip()
    assert 'not run' not in want, want
    assert have == want, 'README.md benchmark summary is stale or edited by hand: ' \
                         'run .venv/bin/python bench/update_readme.py'


def test_benchmarks_md_sections_are_from_the_results_files():
    """Each section of BENCHMARKS.md comes from the same run as its results file
    (date and commit), so README's figures (from the files) are BENCHMARKS.md's."""
    bc = _bench_common()
    md = (ROOT / 'BENCHMARKS.md').read_text(encoding='utf-8')
    names = re.findall(r'<!-- bench:([A-Za-z0-9_.-]+) -->', md)
    for name in {n for n, _ in bc.README_ROWS}:
        assert name in names, f'README summary uses {name}.json, BENCHMARKS.md has no section'
    for name in names:
        data = bc.load_results(name)
        if data is None:
            continue
        info = bc.result_info(data)
        section = _between(md, *bc.markers(name))
        line = f'- Date: {info["date_utc"]}, git {info.get("git_commit") or "unknown"}'
        assert line in section, (
            f'bench/results/{name}.json ({line[2:]}) is from another run than '
            f'BENCHMARKS.md section {name}: re-run its script (without --no-md), or '
            'restore the results file')


def test_summary_follows_the_results(tmp_path):
    """The generator reads the files: a changed figure changes the table, and
    update_section refreshes only the README it was asked about."""
    import json
    import shutil
    bc = _bench_common()
    results = tmp_path / 'results'
    shutil.copytree(bc.RESULTS_DIR, results)
    data = json.loads((results / 'ros_loop.json').read_text(encoding='utf-8'))
    data['ratios']['graph processes']['median_ratio'] = 1.61
    (results / 'ros_loop.json').write_text(json.dumps(data), encoding='utf-8')
    table = bc.render_readme_summary(results)
    assert '| 1.61x (repeats 1.07-1.43x) | <= 1.5x: NOT met |' in table
    assert table != bc.render_readme_summary()

    readme = tmp_path / 'README.md'
    begin, end = bc.markers(bc.README_SECTION)
    readme.write_text(f'# x\n\n{begin}\nold\n{end}\n\ntail\n', encoding='utf-8')
    before = (ROOT / 'README.md').read_text(encoding='utf-8')
    bc.update_section('x', 'body', md_path=tmp_path / 'BENCHMARKS.md')
    assert (ROOT / 'README.md').read_text(encoding='utf-8') == before
    bc.update_readme(readme, results)
    text = readme.read_text(encoding='utf-8')
    assert text.startswith(f'# x\n\n{begin}\nWhere things stand')
    assert text.endswith(f'{end}\n\ntail\n')
    assert '| 1.61x (repeats ' in text
