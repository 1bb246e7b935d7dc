from dataclasses import dataclass

import pytest

from magshield.config import from_mapping, load_config_file, parse_config_arg


@dataclass
class P:
    a: float = 1.0
    b: int = 2


def test_from_mapping_and_unknown_key():
    assert from_mapping(P, {"b": 5}) == P(1.0, 5)
    assert from_mapping(P, None) == P()
    with pytest.raises(KeyError, match=r"thing: unknown key\(s\) \['c'\]"):
        from_mapping(P, {"c": 1}, error=KeyError, what="thing")


def test_config_files(tmp_path):
    (tmp_path / "p.toml").write_text("a = 3.0\n")
    (tmp_path / "p.json").write_text('{"b": 4}')
    (tmp_path / "bad.toml").write_text("a = = 3\n")
    assert load_config_file(tmp_path / "p.toml") == {"a": 3.0}
    assert parse_config_arg(str(tmp_path / "p.json")) == {"b": 4}
    assert parse_config_arg('{"a": 2}') == {"a": 2}
    with pytest.raises(ValueError, match="bad.toml"):
        load_config_file(tmp_path / "bad.toml")
    with pytest.raises(ValueError, match="missing.toml"):
        load_config_file(tmp_path / "missing.toml")
