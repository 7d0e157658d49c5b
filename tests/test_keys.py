"""`pickplace keys init`, the TLS options and the fail-closed rules of the CLI."""

from __future__ import annotations

import datetime
import ipaddress
import json
import stat
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import NameOID
from nodes_helpers import free_port
from process_helpers import START_TIMEOUT, run_cli, spawner

from pickplace.cli import bounds
from pickplace.cli.main import main
from pickplace.cli.security import is_loopback
from pickplace.comm.bus import Keys
from pickplace.comm.certificates import MAX_DAYS
from pickplace.comm.security import Identity, access_control, tls_options
from pickplace.comm.zenoh_bus import ZenohOptions, _config

SET = ["ca.crt"] + [f"{i}.{s}" for i in ("robot", "operator", "observer") for s in ("crt", "key")]


def _load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _common_name(cert: x509.Certificate) -> str:
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)


def test_keys_init_writes_a_ca_and_one_pair_per_identity(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "keys"
    assert main(["keys", "init", str(folder), "--host", "robot.lan", "--host", "10.1.2.3"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == sorted(SET)
    ca = _load(folder / "ca.crt")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    now = datetime.datetime.now(datetime.UTC)
    for identity in ("robot", "operator", "observer"):
        cert = _load(folder / f"{identity}.crt")
        cert.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        assert _common_name(cert) == identity
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        lifetime = cert.not_valid_after_utc - cert.not_valid_before_utc
        assert abs(lifetime - datetime.timedelta(days=365)) < datetime.timedelta(seconds=1)
        assert cert.not_valid_before_utc <= now <= cert.not_valid_after_utc
        alt = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(alt.get_values_for_type(x509.DNSName)) == {"localhost", "robot.lan"}
        assert set(alt.get_values_for_type(x509.IPAddress)) == {
            ipaddress.ip_address("127.0.0.1"),
            ipaddress.ip_address("10.1.2.3"),
        }
        key_path = folder / f"{identity}.key"
        assert stat.S_IMODE(key_path.stat().st_mode) == 0o600
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        assert key.public_key() == cert.public_key()  # the pair belongs together
    assert not list(folder.glob(".keys-*"))  # the staging folder is gone
    assert "wrote" in capsys.readouterr().out


def test_keys_init_days_sets_the_validity(tmp_path: Path) -> None:
    assert main(["keys", "init", str(tmp_path / "k"), "--days", "7"]) == 0
    cert = _load(tmp_path / "k" / "operator.crt")
    lifetime = cert.not_valid_after_utc - cert.not_valid_before_utc
    assert abs(lifetime - datetime.timedelta(days=7)) < datetime.timedelta(seconds=1)


def test_keys_init_refuses_to_overwrite_a_key_set(tmp_path: Path) -> None:
    folder = tmp_path / "keys"
    assert run_cli("keys", "init", str(folder)).returncode == 0
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    done = run_cli("keys", "init", str(folder))
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1
    assert "refusing to overwrite" in done.stderr
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_keys_init_refuses_even_one_leftover_file(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "keys"
    folder.mkdir()
    (folder / "observer.key").write_text("someone's key")
    assert main(["keys", "init", str(folder)]) == 2
    assert "observer.key" in capsys.readouterr().err
    assert [p.name for p in folder.iterdir()] == ["observer.key"]
    assert (folder / "observer.key").read_text() == "someone's key"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--days", "0"], "argument --days: must be 1 to 3650 days, got 0"),
        (["--days", "100000"], "argument --days: must be 1 to 3650 days, got 100000"),
        (["--days", "9" * 30], "argument --days: must be 1 to 3650 days, got " + "9" * 30),
        (["--host", "bad host!"], "neither an IP address nor a DNS name"),
    ],
)
def test_keys_init_bad_input_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys, args: list[str], message: str
) -> None:
    folder = tmp_path / "keys"
    try:
        code = main(["keys", "init", str(folder), *args])
    except SystemExit as exc:  # a bound checked while parsing: argparse's own exit
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not folder.exists() or not list(folder.iterdir())


def test_tls_options_name_a_missing_file(tmp_path: Path) -> None:
    assert main(["keys", "init", str(tmp_path / "k")]) == 0
    (tmp_path / "k" / "operator.key").unlink()
    with pytest.raises(Exception, match=r"cannot read .*operator\.key"):
        tls_options(tmp_path / "k", "operator")
    with pytest.raises(Exception, match="--identity must be one of"):
        tls_options(tmp_path / "k", "admin")


def test_a_private_key_others_may_read_is_refused(tmp_path: Path) -> None:
    assert main(["keys", "init", str(tmp_path / "k")]) == 0
    key = tmp_path / "k" / "operator.key"
    key.chmod(0o644)
    with pytest.raises(Exception, match=r"operator\.key may be read by others \(mode 0644\)"):
        tls_options(tmp_path / "k", "operator")
    key.chmod(0o600)
    assert tls_options(tmp_path / "k", "operator").private_key == key


def test_with_tls_a_plain_tcp_endpoint_is_refused(tmp_path: Path, capsys) -> None:
    assert main(["keys", "init", str(tmp_path / "k")]) == 0
    code = main(
        ["move", "0.3", "0", "0.2", "--connect", "tcp/127.0.0.1:7447", "--tls", str(tmp_path / "k")]
    )
    assert code == 2
    assert "no fallback to plain TCP" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tls/127.0.0.2:7447", True),
        ("tcp/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.1.4:7447#iface=eth0", False),
        ("tcp/robot.lan:7447", False),
        ("udp/10.0.0.1:7447", False),
    ],
)
def test_is_loopback(endpoint: str, loopback: bool) -> None:
    assert is_loopback(endpoint) is loopback


def test_robot_refuses_to_listen_beyond_loopback_in_the_clear() -> None:
    done = run_cli("robot", "--listen", f"tcp/0.0.0.0:{free_port()}")
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1
    assert "without --tls" in done.stderr


@pytest.mark.zenoh
def test_robot_with_insecure_listens_beyond_loopback_with_a_warning(tmp_path: Path) -> None:
    with spawner(tmp_path) as spawn:
        robot = spawn("robot", "robot", "--listen", f"tcp/0.0.0.0:{free_port()}", "--insecure")
        robot.wait_for_output("Ctrl-C stops", START_TIMEOUT)
        assert "warning: listening on tcp/0.0.0.0" in robot.errors()


def test_a_zenoh_config_without_listen_listens_nowhere(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    config = _config(ZenohOptions(config_file=str(path)))
    assert json.loads(config.get_json("listen/endpoints")) == []
    # one that names its endpoints keeps them
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7500"] } }')
    config = _config(ZenohOptions(config_file=str(path)))
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7500"]


def test_the_access_control_is_valid_for_zenoh_and_denies_by_default() -> None:
    section = access_control(Keys("crane"))
    config = zenoh.Config()
    config.insert_json5("access_control", json.dumps(section))  # Zenoh rejects a bad one
    assert section["default_permission"] == "deny"
    policies = {p["subjects"][0]: set(p["rules"]) for p in section["policies"]}
    rules = {r["id"]: r for r in section["rules"]}
    observer = [rules[name] for name in policies[Identity.OBSERVER.value]]
    # the observer sends nothing to the robot but subscriptions and liveliness interest
    ingress = {m for r in observer if "ingress" in r["flows"] for m in r["messages"]}
    assert ingress == {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"}
    # nobody but the robot itself may put anything towards it
    for identity in (Identity.OPERATOR, Identity.OBSERVER):
        for name in policies[identity.value]:
            rule = rules[name]
            assert not ("ingress" in rule["flows"] and "put" in rule["messages"]), name


def test_robot_refuses_a_config_file_that_listens_beyond_loopback(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(f'{{ mode: "peer", listen: {{ endpoints: ["tcp/0.0.0.0:{free_port()}"] }} }}')
    done = run_cli("robot", "--zenoh-config", str(path))
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1
    assert "refusing to listen on tcp/0.0.0.0" in done.stderr


def test_the_days_flag_and_the_key_set_agree_on_the_longest_validity() -> None:
    """The flag is checked while parsing, create_key_set again for callers of the API."""
    assert bounds.DAYS.high == MAX_DAYS
