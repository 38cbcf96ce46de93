"""A missing, truncated, foreign or damaged model file is reported with its path and its fault."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from sb3_demodice import BC
from sb3_demodice.common.model_files import ModelFileError


@pytest.fixture(scope="module")
def saved(pendulum_datasets: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    data = (pendulum_datasets["expert"], pendulum_datasets["random"])
    model = BC("MlpPolicy", "Pendulum-v1", *data, policy_kwargs={"net_arch": [8]})
    path = tmp_path_factory.mktemp("models") / "bc.zip"
    model.save(path)
    return path


def test_a_missing_file_is_named_without_a_doubled_suffix(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError) as error:
        BC.load(tmp_path / "does_not_exist.zip")
    assert f"'{tmp_path / 'does_not_exist.zip'}'" in str(error.value) and ".zip.zip" not in str(error.value)
    with pytest.raises(FileNotFoundError, match=r"does_not_exist' nor at '.*does_not_exist\.zip'"):
        BC.load(str(tmp_path / "does_not_exist"))


def test_the_suffix_may_be_left_out(saved: Path) -> None:
    assert BC.load(saved.with_suffix("")).policy is not None


def test_truncated_foreign_and_damaged_files_are_named_with_their_fault(saved: Path, tmp_path: Path) -> None:
    raw = saved.read_bytes()
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match=rf"'{truncated}' \(\d+ bytes\) is truncated"):
        BC.load(truncated)
    foreign = tmp_path / "foreign.zip"
    foreign.write_bytes(b"not a zip at all")
    with pytest.raises(ModelFileError, match=rf"'{foreign}' \(16 bytes\) is not a zip file"):
        BC.load(foreign)
    other_zip = tmp_path / "other.zip"
    with zipfile.ZipFile(other_zip, "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(ModelFileError, match=r"without \['data', 'policy.pth'\]"):
        BC.load(other_zip)
    with zipfile.ZipFile(saved) as archive:
        info = archive.getinfo("data")
    flipped = bytearray(raw)
    # a byte inside the stored 'data' entry: the zip directory is intact, the CRC is not
    offset = info.header_offset + 30 + len(info.filename) + len(info.extra) + 10
    flipped[offset] ^= 0xFF
    damaged = tmp_path / "damaged.zip"
    damaged.write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError, match=rf"'{damaged}' .*'data'"):
        BC.load(damaged)
