"""The container entrypoint maps SWARM_* variables onto the documented command lines."""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from project_files import project_module

_entrypoint = project_module("deploy/entrypoint.py")
EntrypointError = _entrypoint.EntrypointError
_read_name, agent_id, command = _entrypoint._read_name, _entrypoint.agent_id, _entrypoint.command
nameserver, ptr_lookup = _entrypoint.nameserver, _entrypoint.ptr_lookup
replica_index = _entrypoint.replica_index

ENTRYPOINT = Path(__file__).resolve().parents[1] / "deploy" / "entrypoint.py"


def no_dns() -> str:
    raise AssertionError("the replica name must not be looked up when SWARM_AGENT_ID is set")


def test_defaults() -> None:
    assert command("channel", {})[1:] == ["-m", "rangeswarm.channel", "--scenario",
                                          "/scenarios/paper.toml", "--listen",
                                          "tcp/0.0.0.0:7447", "--out", "/runs/run"]
    assert command("agent", {}, lambda: "p-agents-1.p_default")[-2:] == ["--id", "0"]


def test_explicit_id_wins_and_offset_shifts_replicas() -> None:
    assert agent_id({"SWARM_AGENT_ID": "7", "SWARM_AGENT_ID_OFFSET": "3"}, no_dns) == 7
    assert agent_id({"SWARM_AGENT_ID": "", "SWARM_AGENT_ID_OFFSET": "3"},
                    lambda: "proj-agents-2") == 4


@pytest.mark.parametrize(("name", "index"), [("proj-agents-12", 12), ("proj_agents_3", 3),
                                             ("a-b-c-agents-5.net-x_default", 5)])
def test_replica_index(name: str, index: int) -> None:
    assert replica_index(name) == index


def test_errors_name_the_variable() -> None:
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID"):
        replica_index("3f2a9c0d1e7b")  # a bare container id: no replica number
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID: must be an integer"):
        agent_id({"SWARM_AGENT_ID": "one", "SWARM_AGENT_ID_OFFSET": "0"})
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID_OFFSET: must be >= 0"):
        command("agent", {"SWARM_AGENT_ID_OFFSET": "-1"}, lambda: "p-agents-1")
    with pytest.raises(EntrypointError, match="role"):
        command("router", {})


def test_zenoh_config_and_remote_router_are_passed_through() -> None:
    env = {"SWARM_CONNECT": "tcp/10.1.2.3:7447", "SWARM_ZENOH_CONFIG": "/etc/zenoh.json5",
           "SWARM_AGENT_ID": "1", "SWARM_RUN": "r9", "OTHER": "ignored"}
    argv = command("agent", env, no_dns)
    assert argv[1:] == ["-m", "rangeswarm.agents", "--connect", "tcp/10.1.2.3:7447", "--scenario",
                        "/scenarios/paper.toml", "--id", "1",
                        "--zenoh-config", "/etc/zenoh.json5"]
    assert command("viz", env)[-3:-2] == ["/runs/r9/session.rrd"]


def test_main_execs_the_role_with_its_arguments(tmp_path: Path) -> None:
    fake = tmp_path / "rangeswarm" / "viz"  # a stand-in package first on PYTHONPATH
    fake.mkdir(parents=True)
    (fake.parent / "__init__.py").write_text("")
    (fake / "__main__.py").write_text("import json, sys\nprint(json.dumps(sys.argv[1:]))\n")
    env = {"PATH": os.environ.get("PATH", ""), "PYTHONPATH": str(tmp_path),
           "SWARM_RUN": "r2", "SWARM_CONNECT": "tcp/127.0.0.1:1"}
    proc = subprocess.run([sys.executable, str(ENTRYPOINT), "viz"], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == ["--connect", "tcp/127.0.0.1:1", "--run", "r2",
                                       "--record", "/runs/r2/session.rrd"]
    bad = subprocess.run([sys.executable, str(ENTRYPOINT), "router"], capture_output=True,
                         text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "role" in bad.stderr


def encode(name: str) -> bytes:
    return b"".join(bytes([len(p)]) + p.encode() for p in name.split(".")) + b"\0"


class FakeDns:
    """A one-shot DNS server on loopback answering one PTR query with ``answer`` (bytes of
    the rdata) or with rcode ``rcode``; records the question's name."""

    def __init__(self, answer: bytes = b"", rcode: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.asked = ""
        self.thread = threading.Thread(target=self.serve, args=(answer, rcode))
        self.thread.start()

    def serve(self, answer: bytes, rcode: int) -> None:
        with self.sock:
            self.sock.settimeout(10)
            query, peer = self.sock.recvfrom(512)
            qid = struct.unpack("!H", query[:2])[0]
            self.asked, end = _read_name(query, 12)
            question = query[12:end + 4]
            ancount = 0 if rcode else 1
            reply = struct.pack("!6H", qid, 0x8180 | rcode, 1, ancount, 0, 0) + question
            if ancount:
                reply += struct.pack("!HHHIH", 0xC00C, 12, 1, 0, len(answer)) + answer
            self.sock.sendto(reply, peer)


def test_ptr_lookup_asks_the_dns_server_for_the_compose_name() -> None:
    dns = FakeDns(encode("proj-agents-5.proj_default"))
    assert ptr_lookup("172.18.0.7", "127.0.0.1", dns.port) == "proj-agents-5.proj_default"
    dns.thread.join(5)
    assert dns.asked == "7.0.18.172.in-addr.arpa"


def test_ptr_lookup_follows_compression_pointers() -> None:
    # rdata "proj-agents-2" followed by a pointer to the question's "in-addr.arpa" label
    in_addr = 12 + len(encode("9.0.0.10")) - 1  # offset of that label in the reply
    dns = FakeDns(b"\x0dproj-agents-2" + struct.pack("!H", 0xC000 | in_addr))
    assert ptr_lookup("10.0.0.9", "127.0.0.1", dns.port) == "proj-agents-2.in-addr.arpa"
    dns.thread.join(5)


def test_ptr_lookup_without_record_names_the_fix() -> None:
    dns = FakeDns(rcode=3)  # NXDOMAIN
    with pytest.raises(EntrypointError, match="no PTR record"):
        ptr_lookup("10.0.0.9", "127.0.0.1", dns.port)
    dns.thread.join(5)


def test_nameserver_reads_resolv_conf(tmp_path: Path) -> None:
    conf = tmp_path / "resolv.conf"
    conf.write_text("# docker\nsearch lab\nnameserver 127.0.0.11\nnameserver 1.1.1.1\n")
    assert nameserver(str(conf)) == "127.0.0.11"
    conf.write_text("search lab\n")
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID"):
        nameserver(str(conf))


def test_ptr_lookup_rejects_a_truncated_answer() -> None:
    dns = FakeDns(b"\x0dproj-ag")  # label longer than the data
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID"):
        ptr_lookup("10.0.0.9", "127.0.0.1", dns.port)
    dns.thread.join(5)


def test_packed_agent_containers_and_waiting_for_viz() -> None:
    env = {"SWARM_AGENTS_PER_CONTAINER": "3", "SWARM_AGENT_ID_OFFSET": "10"}
    argv = command("agent", env, lambda: "proj-agents-2")
    assert argv[argv.index("--id") + 1:] == ["13", "14", "15"]  # replica 2: 3 * 1 + 10
    assert command("agent", {**env, "SWARM_AGENT_ID": "0"}, no_dns)[-3:] == ["0", "1", "2"]
    with pytest.raises(EntrypointError, match="SWARM_AGENTS_PER_CONTAINER"):
        command("agent", {"SWARM_AGENTS_PER_CONTAINER": "0"}, lambda: "p-agents-1")
    assert command("channel", {"SWARM_WAIT_VIZ": "1"})[-1] == "--wait-viz"
    assert "--wait-viz" not in command("channel", {"SWARM_WAIT_VIZ": "0"})
    with pytest.raises(EntrypointError, match="SWARM_WAIT_VIZ"):
        command("channel", {"SWARM_WAIT_VIZ": "maybe"})


def test_viz_accepts_the_zenoh_config_the_entrypoint_passes(tmp_path: Path) -> None:
    from rangeswarm.viz.process import build_parser, client_config

    cfg_file = tmp_path / "zenoh.json5"
    cfg_file.write_text('{ transport: { link: { tx: { lease: 2345 } } } }\n')
    argv = command("viz", {"SWARM_RUN": "r9", "SWARM_ZENOH_CONFIG": str(cfg_file)})
    args = build_parser().parse_args(argv[3:])  # after: python -m rangeswarm.viz
    assert args.zenoh_config == str(cfg_file)
    cfg = client_config(args.connect, args.zenoh_config)
    assert cfg.get_json("transport/link/tx/lease") == "2345"
    assert cfg.get_json("mode") == '"client"'
