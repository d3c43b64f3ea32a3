"""The SROS2 deployment of docker/compose.yaml: keystore, signatures, schemas and policy, checked offline.

No Docker engine and no DDS Security here (the venv's Fast DDS has no security plugins, which the last
test shows), so the deployment is checked as files: ``docker/sros2/make_keystore.sh`` makes a keystore in a
temporary folder; its certificates must chain to their own CA and not to the other one (``openssl verify``),
the governance and every permissions document must verify against the permissions CA and no other key
(``openssl smime -verify``, the check Fast DDS makes with ``PKCS7_verify``), and the XML must be valid
against the OMG DDS Security schemas. The policy is checked against the running nodes: every endpoint each
node creates is allowed to its enclave, its enclave publishes nothing else, and the topics that move the
vehicle have exactly the writers docs/security.md names.
"""

from __future__ import annotations

import fnmatch
import importlib.util
import json
import os
import shutil
import stat
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from hpf_bringup.scenario import MAVLINK_NODE, NODES, SUPERVISOR
from ros_harness import REPO, ros_env

SROS2 = REPO / "docker" / "sros2"
SCHEMAS = SROS2 / "schemas"
POLICY = SROS2 / "policy.xml"
COMPOSE = REPO / "docker" / "compose.yaml"
COMPOSE_SROS2 = REPO / "docker" / "compose.sros2.yaml"
DOMAIN = 42
ENCLAVE_FILES = ("cert.pem", "key.pem", "identity_ca.cert.pem", "permissions_ca.cert.pem", "governance.p7s",
                 "permissions.xml", "permissions.p7s")
#: The DDS topics whose writers decide what the vehicle does, and the only enclaves that may write them.
WRITERS = {
    "rt/goal_pose": {"/mission", "/rviz"},
    "rt/hpf/guidance": {"/planner"},
    "rt/hpf/heartbeat": {"/planner"},
    "rt/uav/cmd": {"/controller"},
    "rt/uav/controller_heartbeat": {"/controller"},
    "rt/uav/odom": {"/simulator", "/mavlink_bridge"},
    "rt/clock": {"/simulator"},
    "rq/planner_node/change_stateRequest": {"/mission"},
    "rq/controller_node/change_stateRequest": {"/mission"},
    "rq/controller_node/set_parametersRequest": {"/controller"},
}

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make the keystore")


def _dds_policy():
    spec = importlib.util.spec_from_file_location("dds_policy", SROS2 / "dds_policy.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["dds_policy"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


dds_policy = _dds_policy()


def _lxml():
    return pytest.importorskip("lxml.etree", reason="lxml (pinned in requirements.txt) validates XML against XSD")


def _openssl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, timeout=30)


@pytest.fixture(scope="module")
def keystore(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sros2") / "keystore"
    proc = subprocess.run([str(SROS2 / "make_keystore.sh"), "--domain", str(DOMAIN), str(path)],
                          env=dict(os.environ, PYTHON=sys.executable), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return path


@pytest.fixture(scope="module")
def enclaves() -> list[str]:
    return [e.get("path") for e in dds_policy.load_policy(POLICY).iter("enclave")]


def _grant(keystore: Path, enclave: str) -> ET.Element:
    grants = ET.parse(keystore / "enclaves" / enclave.lstrip("/") / "permissions.xml").getroot().findall(
        "permissions/grant")
    assert len(grants) == 1 and grants[0].get("name") == enclave
    return grants[0]


def _allowed(grant: ET.Element, direction: str) -> list[str]:
    return [t.text for t in grant.findall(f"allow_rule/{direction}/topics/topic")]


def _may(grant: ET.Element, direction: str, dds_name: str) -> bool:
    return any(fnmatch.fnmatchcase(dds_name, expr) for expr in _allowed(grant, direction))


# ---------------------------------------------------------------- keystore and signatures
def test_keystore_has_the_sros2_layout_and_private_keys_stay_private(keystore: Path, enclaves: list[str]) -> None:
    for ca in ("identity_ca", "permissions_ca"):
        assert (keystore / "public" / f"{ca}.cert.pem").is_file()
        assert stat.S_IMODE((keystore / "private" / f"{ca}.key.pem").stat().st_mode) == 0o600
    assert stat.S_IMODE((keystore / "private").stat().st_mode) == 0o700
    assert (keystore / "enclaves" / "governance.p7s").is_file()
    assert len(enclaves) == len(set(enclaves)) == 8
    made = sorted(p.parent.name for p in (keystore / "enclaves").glob("*/key.pem"))
    assert made == sorted(e.lstrip("/") for e in enclaves)
    for enclave in enclaves:
        folder = keystore / "enclaves" / enclave.lstrip("/")
        assert sorted(p.name for p in folder.iterdir()) == sorted(ENCLAVE_FILES), enclave
        assert stat.S_IMODE((folder / "key.pem").stat().st_mode) == 0o600, enclave
        # the copies an enclave folder carries are the keystore's own (one folder is all a host needs)
        assert (folder / "governance.p7s").read_bytes() == (keystore / "enclaves" / "governance.p7s").read_bytes()
        for ca in ("identity_ca", "permissions_ca"):
            assert (folder / f"{ca}.cert.pem").read_bytes() == (keystore / "public" / f"{ca}.cert.pem").read_bytes()


def test_each_enclave_certificate_chains_to_the_identity_ca_only(keystore: Path, enclaves: list[str]) -> None:
    identity_ca, permissions_ca = (str(keystore / "public" / f"{ca}.cert.pem")
                                   for ca in ("identity_ca", "permissions_ca"))
    for ca in (identity_ca, permissions_ca):
        text = _openssl("x509", "-in", ca, "-noout", "-text").stdout
        assert "CA:TRUE" in text and "ecdsa-with-SHA256" in text and "prime256v1" in text, ca
    for enclave in enclaves:
        cert = str(keystore / "enclaves" / enclave.lstrip("/") / "cert.pem")
        ok = _openssl("verify", "-CAfile", identity_ca, cert)
        assert ok.returncode == 0 and ok.stdout.strip().endswith("OK"), ok.stdout + ok.stderr
        assert _openssl("verify", "-CAfile", permissions_ca, cert).returncode != 0, enclave
        # the grant names the certificate's subject: CN=<enclave path>
        subject = _openssl("x509", "-in", cert, "-noout", "-subject", "-nameopt", "RFC2253").stdout.strip()
        assert subject == f"subject=CN={enclave}"
        assert _grant(keystore, enclave).findtext("subject_name") == f"CN={enclave}"
        text = _openssl("x509", "-in", cert, "-noout", "-text").stdout
        assert "CA:FALSE" in text and "ecdsa-with-SHA256" in text and "prime256v1" in text, enclave


def _smime_verify(p7s: Path, ca: Path) -> subprocess.CompletedProcess:
    return _openssl("smime", "-verify", "-text", "-in", str(p7s), "-CAfile", str(ca))


def test_governance_and_permissions_are_signed_by_the_permissions_ca(keystore: Path, enclaves: list[str],
                                                                       tmp_path: Path) -> None:
    public = keystore / "public"
    permissions_ca, identity_ca = public / "permissions_ca.cert.pem", public / "identity_ca.cert.pem"
    signed = [keystore / "enclaves" / "governance"] + [keystore / "enclaves" / e.lstrip("/") / "permissions"
                                                       for e in enclaves]
    for doc in signed:
        p7s = doc.with_suffix(".p7s")
        assert p7s.read_text().startswith("MIME-Version: 1.0"), "S/MIME, as Fast DDS's SMIME_read_PKCS7 reads it"
        ok = _smime_verify(p7s, permissions_ca)
        assert ok.returncode == 0, ok.stderr
        assert ok.stdout.replace("\r\n", "\n") == doc.with_suffix(".xml").read_text(), "the signed text is the XML"
        assert _smime_verify(p7s, identity_ca).returncode != 0, f"{p7s} verifies against the identity CA"
    # a host cannot relax its rules: an edited governance (no encryption) no longer verifies
    tampered = tmp_path / "governance.p7s"
    text = (keystore / "enclaves" / "governance.p7s").read_text()
    assert "<data_protection_kind>ENCRYPT<" in text
    tampered.write_text(text.replace("<data_protection_kind>ENCRYPT<", "<data_protection_kind>NONE<"))
    assert _smime_verify(tampered, permissions_ca).returncode != 0


def test_permissions_are_valid_while_the_certificate_is(keystore: Path, enclaves: list[str]) -> None:
    from datetime import UTC, datetime

    for enclave in enclaves:
        cert = str(keystore / "enclaves" / enclave.lstrip("/") / "cert.pem")
        dates = dict(line.split("=", 1) for line in _openssl("x509", "-in", cert, "-noout", "-dates").stdout.split("\n")
                     if "=" in line)
        grant = _grant(keystore, enclave)
        for field, key in (("not_before", "notBefore"), ("not_after", "notAfter")):
            cert_time = datetime.strptime(dates[key].replace("  ", " "), "%b %d %H:%M:%S %Y %Z")
            assert datetime.fromisoformat(grant.findtext(f"validity/{field}")) == cert_time, (enclave, field)
        assert cert_time.replace(tzinfo=UTC) > datetime.now(UTC)


# ---------------------------------------------------------------- schemas
def test_governance_and_permissions_are_valid_omg_dds_security_xml(keystore: Path, enclaves: list[str]) -> None:
    etree = _lxml()
    for kind, docs in (("governance", [keystore / "enclaves" / "governance.xml"]),
                       ("permissions", [keystore / "enclaves" / e.lstrip("/") / "permissions.xml" for e in enclaves])):
        schema = etree.XMLSchema(etree.parse(str(SCHEMAS / f"omg_shared_ca_{kind}.xsd")))
        for doc in docs:
            tree = etree.parse(str(doc))
            assert schema.validate(tree), f"{doc}: {schema.error_log}"
    gov = ET.parse(keystore / "enclaves" / "governance.xml").getroot().find("domain_access_rules/domain_rule")
    assert gov.findtext("domains/id") == str(DOMAIN)
    assert gov.findtext("allow_unauthenticated_participants") == "false"
    assert gov.findtext("enable_join_access_control") == "true"
    rule = gov.find("topic_access_rules/topic_rule")
    assert rule.findtext("topic_expression") == "*"
    assert rule.findtext("enable_write_access_control") == rule.findtext("enable_read_access_control") == "true"


def test_policy_is_sros2_policy_format_and_includes_resolve_as_libxml2_does() -> None:
    etree = _lxml()
    schema = etree.XMLSchema(etree.parse(str(SCHEMAS / "sros2_policy.xsd")))
    reference = etree.parse(str(POLICY))
    reference.xinclude()  # what sros2's load_policy does
    assert schema.validate(reference), schema.error_log
    ours = dds_policy.load_policy(POLICY)

    def elements(parent) -> list:  # lxml keeps comments, ElementTree drops them
        return [c for c in parent if isinstance(c.tag, str)]

    def rules(group) -> list:  # the qualifiers, without the xml:base that XInclude adds
        return sorted((k, v) for k, v in group.attrib.items() if not k.startswith("{"))

    def listing(root) -> list:
        return [(e.get("path"), [(p.get("node"), [(g.tag, rules(g), [i.text.strip() for i in elements(g)])
                                                   for g in elements(p)]) for p in e.findall("profiles/profile")])
                for e in root.findall("enclaves/enclave")]

    assert listing(ours) == listing(reference.getroot())


# ---------------------------------------------------------------- who may write what
@pytest.mark.parametrize("topic", sorted(WRITERS))
def test_only_the_named_enclaves_may_write(keystore: Path, enclaves: list[str], topic: str) -> None:
    writers = {e for e in enclaves if _may(_grant(keystore, e), "publish", topic)}
    assert writers == WRITERS[topic]


def test_no_enclave_publishes_by_pattern_and_everything_else_is_denied(keystore: Path, enclaves: list[str]) -> None:
    for enclave in enclaves:
        grant = _grant(keystore, enclave)
        assert grant.findtext("default") == "DENY" and grant.find("deny_rule") is None
        patterns = [t for t in _allowed(grant, "publish") if set(t) & set("*?[]")]
        # no topic by pattern; the one pattern is the parameter services of the node tf2 starts inside rviz2
        assert all(enclave == "/rviz" and t[:2] in ("rq", "rr") and t[2:].startswith("/transform_listener_impl_*/")
                   for t in patterns), (enclave, patterns)
        assert all(r.findtext("domains/id") == str(DOMAIN) for r in grant.findall("allow_rule"))


_PROBE = r"""
import json, os, socket, sys
import rclpy
from hpf_bringup.mission_node import MissionSupervisor, SupervisorConfig
from hpf_bringup.report import MissionRecord
from hpf_bringup.ros_mission import node_class
from hpf_bringup.scenario import MAVLINK_NODE, NODES

sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sink.bind(("127.0.0.1", 0))  # the gcs bridge's ground station: swallows its packets


def free_port():
    spare = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spare.bind(("127.0.0.1", 0))
    port = spare.getsockname()[1]
    spare.close()
    return port


found = {}
# offboard a second time if its udpin port was taken between the probe and the bind (a DDS participant's
# socket): its configure fails then, and it has none of its endpoints
links = [("gcs", lambda: f"udpout:127.0.0.1:{sink.getsockname()[1]}")] + \
    [("offboard", lambda: f"udpin:127.0.0.1:{free_port()}")] * 3
for mode, connection in links:
    if mode == "offboard" and "/uav/odom" in found.get("mavlink_bridge_node", {}).get("publish", []):
        break
    rclpy.init(args=["--ros-args", "-p", "use_sim_time:=true", "-p", f"mode:={mode}",
                     "-p", f"connection:={connection()}"])
    nodes = [node_class(pkg, exe)() for pkg, exe, _ in NODES] if mode == "gcs" else []
    nodes.append(node_class(*MAVLINK_NODE[:2])())
    if mode == "gcs":  # last: it subscribes to every topic it sees
        nodes.append(MissionSupervisor(SupervisorConfig(goal_xy=(0.0, 0.0), target_radius_m=1.0, time_limit_s=1.0),
                                       MissionRecord()))
    for node in nodes:
        name, ns = node.get_name(), node.get_namespace()
        entry = found.setdefault(name, {})
        for key, query in (("publish", node.get_publisher_names_and_types_by_node),
                           ("subscribe", node.get_subscriber_names_and_types_by_node),
                           ("serve", node.get_service_names_and_types_by_node),
                           ("call", node.get_client_names_and_types_by_node)):
            entry[key] = sorted(set(entry.get(key, [])) | {n for n, _ in query(name, ns)})
    for node in nodes:
        node.destroy_node()
    rclpy.shutdown()
print("ENDPOINTS " + json.dumps(found))
sys.stdout.flush()
os._exit(0)  # the planner's solver thread and pool: nothing to wait for
"""


def _node_endpoints(domain: int) -> dict[str, dict[str, list[str]]]:
    proc = subprocess.run([sys.executable, "-c", _PROBE], env=ros_env(domain), capture_output=True, text=True,
                          timeout=120, cwd=REPO)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("ENDPOINTS ")]
    assert proc.returncode == 0 and line, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(line[0].removeprefix("ENDPOINTS "))


def _enclave_of(node: str) -> str:
    policy = dds_policy.load_policy(POLICY)
    owners = [e.get("path") for e in policy.iter("enclave")
              if any(fnmatch.fnmatchcase(node, p.get("node")) for p in e.iter("profile"))]
    assert len(owners) == 1, f"node {node}: enclaves {owners}"
    return owners[0]


def test_permissions_allow_every_endpoint_the_nodes_create_and_no_other_write(keystore: Path, ros_domain: int) -> None:
    found = _node_endpoints(ros_domain)
    assert set(found) == {n for _, _, n in (*NODES, MAVLINK_NODE)} | {SUPERVISOR}
    missing: list[str] = []  # and extra writes
    for node, endpoints in found.items():
        enclave = _enclave_of(node)
        grant = _grant(keystore, enclave)
        needs = [("publish", dds_policy.ros_to_dds("topic", t)["topic"]) for t in endpoints["publish"]]
        needs += [("subscribe", dds_policy.ros_to_dds("topic", t)["topic"]) for t in endpoints["subscribe"]]
        for service in endpoints["serve"]:
            dds = dds_policy.ros_to_dds("service", service)
            needs += [("subscribe", dds["request"]), ("publish", dds["reply"])]
        for service in endpoints["call"]:
            dds = dds_policy.ros_to_dds("service", service)
            needs += [("publish", dds["request"]), ("subscribe", dds["reply"])]
        missing += [f"{enclave} ({node}) may not {d} {name}" for d, name in needs if not _may(grant, d, name)]
        if enclave != "/rviz":  # least privilege on writes: the enclave publishes no topic its node does not
            published = {dds_policy.ros_to_dds("topic", t)["topic"] for t in endpoints["publish"]}
            extra = {t for t in _allowed(grant, "publish") if t.startswith("rt/")} - published
            missing += [f"{enclave} may publish {t}, which {node} never does" for t in sorted(extra)]
    assert not missing, "\n".join(missing)


# ---------------------------------------------------------------- the compose override
def test_compose_override_gives_each_service_its_own_existing_enclave(keystore: Path, enclaves: list[str]) -> None:
    base = yaml.safe_load(COMPOSE.read_text())["services"]
    override = yaml.safe_load(COMPOSE_SROS2.read_text())["services"]
    assert set(override) == set(base), "every service of compose.yaml is secured"
    runs = {exe: name for _, exe, name in (*NODES, MAVLINK_NODE)}
    used = []
    for service, spec in override.items():
        env = spec["environment"]
        assert env["ROS_SECURITY_ENABLE"] == "true" and env["ROS_SECURITY_STRATEGY"] == "Enforce", service
        assert env["ROS_SECURITY_KEYSTORE"] == "/keystore" and "ROS_SECURITY_ENCLAVE" not in env, service
        enclave = env["ROS_SECURITY_ENCLAVE_OVERRIDE"]
        used.append(enclave)
        folder = enclave.lstrip("/")
        assert all((keystore / "enclaves" / folder / f).is_file() for f in ENCLAVE_FILES), f"{service}: {enclave}"
        # its own enclave folder and nothing else of the keystore (no other key, no CA key)
        keystore_mounts = [v for v in spec["volumes"] if "/keystore" in v]
        assert keystore_mounts == [f"./sros2/keystore/enclaves/{folder}:/keystore/enclaves/{folder}:ro"], service
        command = " ".join(base[service]["command"])
        node = next((name for exe, name in runs.items() if f" {exe} " in command), None)
        node = node or (SUPERVISOR if "hpf-mission" in command else None)
        assert node is not None and _enclave_of(node) == enclave, f"{service} runs {node}, enclave {enclave}"
    assert len(used) == len(set(used)), "one enclave per service"
    assert set(enclaves) - set(used) == {"/rviz"}, "the only enclave without a service is the operator's RViz"
    text = COMPOSE_SROS2.read_text()
    assert "PyPI wheels" in text and "security" in text and "docs/security.md" in text


# ---------------------------------------------------------------- what the venv's wheels can do
def test_the_venv_fast_dds_has_no_security_plugins_so_a_secured_node_refuses_to_start(keystore: Path,
                                                                                       ros_domain: int) -> None:
    import rclpy

    if not Path(rclpy.__file__).resolve().is_relative_to(Path(sys.prefix).resolve()):
        pytest.skip("rclpy comes from a ROS install, not the venv's wheels")
    libs = sorted(Path(sys.prefix, "lib").glob("libfastrtps.so.*.*.*")) + sorted(
        Path(sys.prefix, "lib").glob("libfastdds.so.*.*.*"))
    assert libs, f"no Fast DDS library under {sys.prefix}/lib"
    data = libs[-1].read_bytes()
    # the names Fast DDS's SecurityPluginFactory matches the dds.sec.*.plugin properties against, and the
    # plugin classes: absent from a build without -DSECURITY=ON
    for name in (b"builtin.PKI-DH", b"builtin.Access-Permissions", b"builtin.AES-GCM-GMAC", b"dds.sec.auth.plugin",
                 b"PKIDH", b"AESGCMGMAC"):
        assert name not in data, f"{libs[-1].name} has {name!r}: its Fast DDS has security; update docs/security.md"
    env = ros_env(ros_domain, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
                  ROS_SECURITY_KEYSTORE=str(keystore), ROS_SECURITY_ENCLAVE_OVERRIDE="/planner")
    code = "import rclpy; rclpy.init(); rclpy.create_node('planner_node'); print('STARTED')"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    said = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "STARTED" not in said, said
    assert "doesn't have the security libraries" in said, said
