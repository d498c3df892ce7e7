"""Issue 9, files: ``analyze`` and ``replay`` given truncated, corrupt, empty, non-MCAP,
directory and permission-denied paths say what is wrong in one line (naming the path) and
exit non-zero, never with a traceback; a truncated recording is still used up to the cut.
An existing output is never overwritten unless asked: the recorder's output file,
analyze's figure directory, quad-flight's recording and run directory.

Both CLIs run in this process (``main(argv)``; a few ms each). The same bad files go to
both, so their behaviour is checked to be consistent. Permission denied as root: chmod
does not stop root, so the read is attempted with the effective uid switched to 'nobody'
(os.seteuid, switched back at once); as a normal user a chmod 000 file is used directly.
Runtime: ~5 s.
"""
from __future__ import annotations

import contextlib
import os
import random
import threading
from pathlib import Path

import pytest

from helpers_ros import make_env

from quad_record.synthetic import SyntheticFlight, write_synthetic_flight

MCAP_MAGIC = b'\x89MCAP0\r\n'


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    """A small valid recording: a 0.4 s synthetic flight (~800 messages) in uncompressed
    16 kB chunks, so that a cut or a byte flip lands among many chunks of plain CDR."""
    from quad_record.bag import BagWriterOptions, CompressionType
    d = tmp_path_factory.mktemp('files')
    p = d / 'good.mcap'
    write_synthetic_flight(p, SyntheticFlight(duration_s=0.4), options=BagWriterOptions(
        compression=CompressionType.NONE, chunk_size_bytes=16 * 1024))
    return p


@pytest.fixture
def ros_domain(monkeypatch):
    """replay publishes: keep it on a domain of its own."""
    monkeypatch.setenv('ROS_DOMAIN_ID', make_env()['ROS_DOMAIN_ID'])
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def _analyze(argv):
    from quad_record.analyze import main
    return main([str(a) for a in argv])


def _replay(argv):
    from quad_record.replay import main
    return main([str(a) for a in argv])


CLIS = {'analyze': (_analyze, []), 'replay': (_replay, ['--rate', '0'])}


def run_cli(which: str, path, capsys, *extra):
    fn, args = CLIS[which]
    capsys.readouterr()
    try:
        rc = fn([path, *args, *extra])
    except SystemExit as e:           # argparse
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, [ln for ln in out.err.splitlines() if ln.strip()]


@contextlib.contextmanager
def as_nobody():
    """Effective uid/gid 65534 for the block when running as root (so file permissions
    apply), else nothing."""
    if os.geteuid() != 0:
        yield
        return
    os.setegid(65534)
    os.seteuid(65534)
    try:
        yield
    finally:
        os.seteuid(0)
        os.setegid(0)


def _make(case: str, good: Path, d: Path) -> Path:
    data = good.read_bytes()
    p = d / f'{case}.mcap'
    if case == 'missing':
        return d / 'no_such_recording.mcap'
    if case == 'empty':
        p.write_bytes(b'')
    elif case == 'text':
        p.write_text('this is a text file, not a recording\n' * 20)
    elif case == 'random_bytes':
        p.write_bytes(random.Random(9).randbytes(4096))
    elif case == 'magic_only':
        p.write_bytes(MCAP_MAGIC)
    elif case == 'header_garbage':
        p.write_bytes(MCAP_MAGIC + random.Random(10).randbytes(2000))
    elif case == 'corrupt_middle':
        b = bytearray(data)
        mid = len(b) // 2
        b[mid:mid + 64] = b'\xff' * 64
        p.write_bytes(bytes(b))
    elif case == 'directory':
        p = d / 'empty_dir'
        p.mkdir()
    elif case == 'bad_metadata':
        p = d / 'bag_dir'
        p.mkdir()
        (p / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
        (p / 'bag_dir_0.mcap').write_bytes(data)
    elif case == 'proc_file':
        return Path('/proc/self/status')
    else:
        raise AssertionError(case)
    return p


#: case -> words one of which the error line must contain.
BAD = {
    'missing': ('no such file',),
    'empty': ('empty',),
    'text': ('not an mcap',),
    'random_bytes': ('not an mcap',),
    'magic_only': ('truncated', 'no topic', 'corrupt'),
    'header_garbage': ('corrupt', 'truncated', 'no topic', 'damaged'),
    'corrupt_middle': ('corrupt', 'crc', 'damaged', 'truncated', 'decompress'),
    'directory': ('no .mcap', 'directory'),
    'bad_metadata': ('yaml',),
    'proc_file': ('not an mcap', 'empty'),
}


@pytest.mark.parametrize('which', list(CLIS))
@pytest.mark.parametrize('case', list(BAD))
def test_bad_recording_gives_one_line_and_nonzero_exit(case, which, good, tmp_path, capsys,
                                                       ros_domain):
    p = _make(case, good, tmp_path)
    rc, out, err = run_cli(which, p, capsys)
    assert rc not in (0, None), (rc, out[-500:], err)
    assert len(err) == 1, err
    line = err[0]
    assert line.startswith(f'{which}: '), line
    assert 'Traceback' not in line
    assert any(w in line.lower() for w in BAD[case]), line
    if case != 'bad_metadata':
        assert str(p) in line, line       # the path that is wrong is named


def _message_count(path) -> int:
    from quad_record.reader import Recording
    return sum(1 for _ in Recording(path).messages())


@pytest.mark.parametrize('fraction', [0.3, 0.7])
def test_truncated_recording_is_used_up_to_the_cut(fraction, good, tmp_path, capsys, ros_domain):
    """What a killed recorder leaves: analyze reports the partial results (and says the
    file is truncated), replay publishes every message before the cut; exit status 3
    (both CLIs' 'truncated')."""
    cut = tmp_path / 'cut.mcap'
    data = good.read_bytes()
    cut.write_bytes(data[:int(len(data) * fraction)])
    n_cut, n_all = _message_count(cut), _message_count(good)
    assert 0 < n_cut < n_all
    rc, out, err = run_cli('analyze', cut, capsys, '--json')
    assert rc == 3 and len(err) == 1 and 'truncated' in err[0], (rc, err)
    import json
    assert json.loads(out)['messages'] == n_cut
    rc, out, err = run_cli('replay', cut, capsys)
    assert rc == 3 and len(err) == 1 and 'truncated' in err[0], (rc, err)
    assert f'published {n_cut} messages' in out, out


@pytest.mark.parametrize('which', list(CLIS))
def test_permission_denied(which, good, tmp_path, capsys, ros_domain):
    import shutil
    import tempfile
    # a directory nobody can enter: the file in it must be the only obstacle
    d = Path(tempfile.mkdtemp(prefix='qf_perm_'))
    try:
        os.chmod(d, 0o755)
        p = d / 'locked.mcap'
        shutil.copy(good, p)
        os.chmod(p, 0)
        run_cli(which, good, capsys)          # imports done before the uid switch
        with as_nobody():
            try:
                open(p, 'rb').close()
                readable = True
            except PermissionError:
                readable = False
            if not readable:
                rc, out, err = run_cli(which, p, capsys)
        if readable:
            pytest.skip('cannot make a file unreadable here (no effective-uid switch)')
        assert rc not in (0, None) and len(err) == 1, (rc, err)
        assert 'permission denied' in err[0].lower() and str(p) in err[0], err[0]
    finally:
        os.chmod(p, 0o644)
        shutil.rmtree(d, ignore_errors=True)


# ---------------------------------------------------------------------------
# existing outputs are kept unless overwriting was asked for
# ---------------------------------------------------------------------------

def _run_recorder(args, capfd, wait_s=15.0):
    """recorder main in this process (the watchdog stops a recorder that did start)."""
    import rclpy
    from quad_record.recorder_node import main
    t = threading.Timer(wait_s, rclpy.try_shutdown)
    t.start()
    try:
        rc = main(['recorder', '--ros-args', *args])
    finally:
        t.cancel()
        rclpy.try_shutdown()
    return rc, [ln for ln in capfd.readouterr().err.splitlines()
                if ln.strip() and not ln.startswith('[INFO]')]


def test_recorder_keeps_an_existing_output(good, tmp_path, capfd, ros_domain):
    out = tmp_path / 'run.mcap'
    out.write_bytes(good.read_bytes())
    before = out.read_bytes()
    capfd.readouterr()
    for name in (out, tmp_path / 'run'):       # '.mcap' is appended to a name without it
        rc, err = _run_recorder(['-p', f'output:={name}'], capfd)
        assert rc == 2 and len(err) == 1 and 'exists' in err[0] and str(out) in err[0], (rc, err)
        assert out.read_bytes() == before
    # asked for: replaced by a new, finished recording (of this empty domain: its own
    # /rosout and /parameter_events at most)
    rc, err = _run_recorder(['-p', f'output:={out}', '-p', 'overwrite:=true',
                             '-p', 'max_duration_s:=0.3'], capfd)
    assert rc == 0, err
    from quad_record.reader import Recording
    rec = Recording(out)
    topics = {m.channel.topic for m in rec.messages()}
    assert rec.truncation is None and topics <= {'/rosout', '/parameter_events'}, topics
    assert out.read_bytes() != before


def test_analyze_keeps_an_existing_output_directory(good, tmp_path, capsys):
    d = tmp_path / 'figures'
    d.mkdir()
    (d / 'mine.txt').write_text('keep me')
    rc, out, err = run_cli('analyze', good, capsys, '-o', d)
    assert rc == 1 and len(err) == 1 and 'exists' in err[0] and str(d) in err[0], (rc, err)
    assert sorted(x.name for x in d.iterdir()) == ['mine.txt']
    # an existing file as -o is refused even with --overwrite
    f = tmp_path / 'a_file'
    f.write_text('keep me too')
    rc, out, err = run_cli('analyze', good, capsys, '-o', f, '--overwrite')
    assert rc == 1 and len(err) == 1 and 'not a directory' in err[0], (rc, err)
    assert f.read_text() == 'keep me too'


@pytest.mark.parametrize('existing', ['recording', 'run_dir'])
def test_quad_flight_keeps_an_existing_recording(existing, tmp_path, capsys):
    """Refused before anything starts (no node process, nothing written)."""
    from quad_mission.cli import main
    mcap, run_dir = tmp_path / 'mine.mcap', tmp_path / 'mine'
    if existing == 'recording':
        mcap.write_bytes(b'my old flight')
    else:
        run_dir.mkdir()
        (run_dir / 'index.html').write_text('old report')
    snapshot = {p: p.read_bytes() for p in tmp_path.rglob('*') if p.is_file()}
    capsys.readouterr()
    rc = main(['--scenario', 'hover', '--name', 'mine', '--out-dir', str(tmp_path),
               '--no-figures'])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2 and len(err) == 1 and 'exists' in err[0], (rc, err)
    assert {p: p.read_bytes() for p in tmp_path.rglob('*') if p.is_file()} == snapshot
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in
                                                                 {mcap, run_dir} if p.exists())
