"""Crash-safe demo files (momagen.io.demos, momagen.cli.Interrupts): kills and signals at any moment
of an append leave whole demos only, and a corrupted array is reported by replay."""

from __future__ import annotations

import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from momagen.io.demos import STAGING_PREFIX, DatasetInfo, DemoWriter, list_demos, load_demo
from momagen.taskspec.task import load_task

SOURCE = load_task("pick_cup").source_demo


def info_of(path: Path) -> DatasetInfo:
    demo = load_demo(path)
    a = demo.attrs
    return DatasetInfo(task=a["task"], robot=a["robot"], backend=a["backend"], backend_config=a["backend_config"],
                       control_hz=a["control_hz"], task_path=a.get("task_path", ""), scene=a.get("scene") or {})


def appending_forever(path: Path, guarded: bool) -> subprocess.Popen:
    """A process that appends pick_cup's source demo to ``path`` again and again (with ``guarded``,
    inside :meth:`Interrupts.deferred`, exiting 130 on a signal as momagen.search does)."""
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_crash_safety import info_of
        from momagen.cli import Interrupts
        from momagen.io.demos import DemoWriter, load_demo
        demo = load_demo({str(SOURCE)!r})
        interrupts = Interrupts().install()
        writer = DemoWriter({str(path)!r}, info_of({str(SOURCE)!r}), mode="a")
        print("ready", flush=True)
        try:
            while True:
                if {guarded}:
                    with interrupts.deferred():
                        writer.append(demo)
                else:
                    writer.append(demo)
        except KeyboardInterrupt:
            writer.close()
            sys.exit(130)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    return proc


def assert_whole(path: Path) -> int:
    source = load_demo(SOURCE)
    demos = list_demos(path)
    assert demos == [f"demo_{i}" for i in range(len(demos))]
    for i in range(len(demos)):
        demo = load_demo(path, i)
        np.testing.assert_array_equal(demo.actions, source.actions)
        np.testing.assert_array_equal(demo.final.q, source.final.q)
    with h5py.File(path, "r") as f:
        assert f["data"].attrs["total"] == len(demos) * source.num_steps or STAGING_PREFIX in "".join(f)
    return len(demos)


def test_kill_9_at_random_moments_of_appends_keeps_whole_demos(tmp_path):
    path = tmp_path / "d.hdf5"
    rng = random.Random()
    count = 0
    for _ in range(4):
        proc = appending_forever(path, guarded=False)
        delay = rng.uniform(0.2, 1.2)
        time.sleep(delay)
        proc.kill()
        proc.wait()
        n = assert_whole(path)
        assert n >= count, f"demos were lost (kill after {delay:.2f} s)"
        count = n
        with DemoWriter(path, info_of(SOURCE), mode="a") as writer:  # the next writer removes the staged demo
            assert writer.num_demos == n
        with h5py.File(path, "r") as f:
            assert not any(k.startswith(STAGING_PREFIX) for k in f)
            assert f["data"].attrs["total"] == n * load_demo(SOURCE).num_steps
    assert count >= 2


def test_a_staged_demo_that_cannot_be_unlinked_is_dropped_by_a_rewrite(tmp_path, monkeypatch):
    """A kill before the staged demo's flush can leave links h5py cannot delete ("len not positive
    after adjustment for EOA", seen once in the random kills above under load): the next writer
    then copies everything else into a new file, and the whole demos stay."""
    path = tmp_path / "d.hdf5"
    with DemoWriter(path, info_of(SOURCE)) as writer:
        writer.append(load_demo(SOURCE))
    with h5py.File(path, "a") as f:
        f.create_group(f"{STAGING_PREFIX}demo_1").create_dataset("actions", data=np.zeros(3))
    unlink = h5py.Group.__delitem__

    def refuse(group, name):
        if name.startswith(STAGING_PREFIX):
            raise KeyError("Couldn't delete link (len not positive after adjustment for EOA)")
        unlink(group, name)
    monkeypatch.setattr(h5py.Group, "__delitem__", refuse)
    with DemoWriter(path, info_of(SOURCE), mode="a") as writer:
        assert writer.num_demos == 1 and writer.append(load_demo(SOURCE)) == "demo_1"
    assert assert_whole(path) == 2
    with h5py.File(path, "r") as f:
        assert not any(k.startswith(STAGING_PREFIX) for k in f) and f.attrs["task"] == "pick_cup"


def test_a_demo_killed_after_its_arrays_but_before_its_move_is_invisible_then_removed(tmp_path):
    path = tmp_path / "d.hdf5"
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_crash_safety import info_of
        from momagen.io.demos import DemoWriter, load_demo
        demo = load_demo({str(SOURCE)!r})
        writer = DemoWriter({str(path)!r}, info_of({str(SOURCE)!r}))
        writer.append(demo)
        writer.file.move = lambda *args: os._exit(3)  # dies with demo_1 written and flushed, not yet in data/
        writer.append(demo)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stderr
    with h5py.File(path, "r") as f:
        assert f"{STAGING_PREFIX}demo_1" in f
    assert assert_whole(path) == 1
    with DemoWriter(path, info_of(SOURCE), mode="a") as writer:
        assert writer.append(load_demo(SOURCE)) == "demo_1"
    with h5py.File(path, "r") as f:
        assert not any(k.startswith(STAGING_PREFIX) for k in f)
    assert assert_whole(path) == 2


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_an_append_finishes_it_and_exits_130(tmp_path, signum):
    path = tmp_path / "d.hdf5"
    proc = appending_forever(path, guarded=True)
    time.sleep(random.uniform(0.3, 1.0))
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    with h5py.File(path, "r") as f:
        assert not any(k.startswith(STAGING_PREFIX) for k in f)  # the demo in progress was finished, not left
    assert assert_whole(path) >= 1


def corrupt_one_byte(path: Path, key: str) -> None:
    """Flip a byte in the middle of the stored bytes of dataset ``key`` (its first chunk)."""
    with h5py.File(path, "r") as f:
        info = f[key].id.get_chunk_info(0)
        offset = info.byte_offset + info.size // 2
    with open(path, "r+b") as raw:
        raw.seek(offset)
        byte = raw.read(1)
        raw.seek(offset)
        raw.write(bytes([byte[0] ^ 0x5A]))


def test_every_array_carries_a_checksum(tmp_path):
    path = tmp_path / "d.hdf5"
    with DemoWriter(path, info_of(SOURCE)) as writer:
        writer.append(load_demo(SOURCE))
    unprotected = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: unprotected.append(name) if isinstance(obj, h5py.Dataset)
                     and not obj.fletcher32 and "crc32" not in obj.attrs else None)
    assert unprotected == []


@pytest.mark.parametrize("key", ["data/demo_0/actions", "data/demo_0/obs/joint_pos", "data/demo_0/states"])
def test_replay_reports_a_flipped_byte_naming_the_file_and_demo(tmp_path, key):
    path = tmp_path / "d.hdf5"
    with DemoWriter(path, info_of(SOURCE)) as writer:
        writer.append(load_demo(SOURCE))
    shutil.copy(path, tmp_path / "good.hdf5")
    corrupt_one_byte(path, key)
    proc = subprocess.run([sys.executable, "-m", "momagen.replay", str(path), "--task", "pick_cup"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and "SUCCESS" not in proc.stdout
    assert str(path) in proc.stderr and key in proc.stderr and "corrupt" in proc.stderr


def test_a_corrupted_string_array_is_reported(tmp_path):
    path = tmp_path / "d.hdf5"
    with DemoWriter(path, info_of(SOURCE)) as writer:
        writer.append(load_demo(SOURCE))
    with h5py.File(path, "a") as f:
        held = f["data/demo_0/datagen_info/held_objects"]
        values = held[()]
        values[0, 0] = b"teapot"
        held[0] = values[0]
    with pytest.raises(Exception, match="held_objects.*CRC-32"):
        load_demo(path)
