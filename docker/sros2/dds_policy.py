r"""Render DDS Security governance and permissions XML from an sros2 policy file (Python stdlib only).

What ``ros2 security create_permission`` does with sros2's ``permissions.xsl``, for hosts without
sros2 (docker/sros2/make_keystore.sh calls it):

- ``xi:include`` with ``xpointer="xpointer(/profile/*)"`` pulls in the children of an included
  profile (the form sros2's templates use);
- a name is resolved against the profile's ``ns`` and ``node``: ``/a`` stays, ``~/a`` becomes
  ``NS/NODE/a``, ``a`` becomes ``NS/a``;
- ROS names become DDS topic names as rmw_fastrtps mangles them: a topic ``/a`` is ``rt/a``; a
  service ``/s`` is ``rq/sRequest`` (to the server) and ``rr/sReply`` (from it). ``reply`` =
  serving (publish ``rr``, subscribe ``rq``), ``request`` = calling (the other way round);
- one grant per enclave, subject ``CN=<enclave path>``, one allow rule with the sorted, unique
  publish and subscribe topics, a second for rmw_fastrtps's ``ros_discovery_info``, default DENY.

Only ALLOW rules and topics and services (no actions): what hpf-nav's policy uses; anything else
raises ``ValueError`` naming the element.

Usage::

    python3 dds_policy.py enclaves POLICY
    python3 dds_policy.py governance --domain 42
    python3 dds_policy.py permissions POLICY /planner --domain 42 --not-before 2025-01-01T00:00:00 \\
        --not-after 2026-01-01T00:00:00
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

__all__ = ["EnclaveRules", "enclave_rules", "governance_xml", "load_policy", "permissions_xml", "ros_to_dds"]

_XI_INCLUDE = "{http://www.w3.org/2001/XInclude}include"
_XPOINTER_CHILDREN = "xpointer(/profile/*)"
_XSI = "http://www.w3.org/2001/XMLSchema-instance"
_OMG = "http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_{}.xsd"
#: rmw_fastrtps's graph topic (not mangled); sros2 allows it for every enclave on that rmw.
ROS_DISCOVERY_TOPIC = "ros_discovery_info"
#: sros2's default governance: authenticated participants only, access control on, all encrypted.
GOVERNANCE = {
    "allow_unauthenticated_participants": "false",
    "enable_join_access_control": "true",
    "discovery_protection_kind": "ENCRYPT",
    "liveliness_protection_kind": "ENCRYPT",
    "rtps_protection_kind": "SIGN",
}
TOPIC_RULE = {
    "enable_discovery_protection": "true",
    "enable_liveliness_protection": "true",
    "enable_read_access_control": "true",
    "enable_write_access_control": "true",
    "metadata_protection_kind": "ENCRYPT",
    "data_protection_kind": "ENCRYPT",
}


@dataclass(frozen=True)
class EnclaveRules:
    """The DDS topics (fnmatch expressions) one enclave may publish and subscribe."""

    path: str
    publish: tuple[str, ...]
    subscribe: tuple[str, ...]


def _resolve_includes(element: ET.Element, base: Path) -> None:
    """Replace every ``xi:include`` under ``element`` by the children of the included profile."""
    for index, child in reversed(list(enumerate(element))):
        if child.tag != _XI_INCLUDE:
            _resolve_includes(child, base)
            continue
        href, xpointer = child.get("href"), child.get("xpointer")
        if not href or xpointer != _XPOINTER_CHILDREN:
            raise ValueError(f"xi:include href={href!r} xpointer={xpointer!r}: "
                             f"only {_XPOINTER_CHILDREN!r} is supported")
        path = (base / href).resolve()
        included = ET.parse(path).getroot()
        _resolve_includes(included, path.parent)
        element.remove(child)
        for offset, grandchild in enumerate(list(included)):
            element.insert(index + offset, grandchild)


def load_policy(path: str | Path) -> ET.Element:
    """The policy's root element with its includes resolved."""
    path = Path(path)
    root = ET.parse(path).getroot()
    if root.tag != "policy" or root.get("version") != "0.2.0":
        raise ValueError(f"{path}: not an sros2 policy of version 0.2.0 (root <{root.tag}>)")
    _resolve_includes(root, path.parent)
    return root


def _fqn(name: str, ns: str, node: str) -> str:
    ns = ns if ns.endswith("/") else ns + "/"
    if name.startswith("/"):
        return name
    if name.startswith("~"):
        return ns + node + name[1:]
    return ns + name


def ros_to_dds(kind: str, name: str) -> dict[str, str]:
    """DDS topic names of a fully qualified ROS topic or service: {"topic": ...} or {"request", "reply"}."""
    if not name.startswith("/"):
        raise ValueError(f"{kind} name {name!r} is not fully qualified")
    if kind == "topic":
        return {"topic": "rt" + name}
    if kind == "service":
        return {"request": f"rq{name}Request", "reply": f"rr{name}Reply"}
    raise ValueError(f"unknown kind {kind!r}")


def enclave_rules(policy: ET.Element, enclave: str) -> EnclaveRules:
    """What ``enclave`` of ``policy`` may publish and subscribe, as DDS topic expressions."""
    found = [e for e in policy.iter("enclave") if e.get("path") == enclave]
    if len(found) != 1:
        raise ValueError(f"enclave {enclave!r}: {len(found)} in the policy, expected one")
    publish: set[str] = set()
    subscribe: set[str] = set()
    for profile in found[0].iter("profile"):
        ns, node = profile.get("ns", "/"), profile.get("node", "")
        for group in profile:
            allowed = {k for k, v in group.attrib.items() if v == "ALLOW"}
            if any(v != "ALLOW" for v in group.attrib.values()) or not allowed:
                raise ValueError(f"enclave {enclave!r}: <{group.tag} {group.attrib}>: "
                                 "only ALLOW qualifiers are supported")
            for item in group:
                name = _fqn((item.text or "").strip(), ns, node)
                if group.tag == "topics" and item.tag == "topic" and allowed <= {"publish", "subscribe"}:
                    topic = ros_to_dds("topic", name)["topic"]
                    if "publish" in allowed:
                        publish.add(topic)
                    if "subscribe" in allowed:
                        subscribe.add(topic)
                elif group.tag == "services" and item.tag == "service" and allowed <= {"reply", "request"}:
                    dds = ros_to_dds("service", name)
                    if "reply" in allowed:  # the server reads requests and writes replies
                        subscribe.add(dds["request"])
                        publish.add(dds["reply"])
                    if "request" in allowed:
                        publish.add(dds["request"])
                        subscribe.add(dds["reply"])
                else:
                    raise ValueError(f"enclave {enclave!r}: <{group.tag}>/<{item.tag}> is not supported")
    return EnclaveRules(enclave, tuple(sorted(publish)), tuple(sorted(subscribe)))


def _sub(parent: ET.Element, tag: str, text: str | None = None) -> ET.Element:
    element = ET.SubElement(parent, tag)
    element.text = text
    return element


def _dds_root(kind: str) -> ET.Element:
    ET.register_namespace("xsi", _XSI)
    return ET.Element("dds", {f"{{{_XSI}}}noNamespaceSchemaLocation": _OMG.format(kind)})


def _domains(parent: ET.Element, domain_id: int) -> None:
    _sub(_sub(parent, "domains"), "id", str(domain_id))


def _text(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def governance_xml(domain_id: int) -> str:
    """sros2's default governance document for one domain."""
    root = _dds_root("governance")
    rule = _sub(_sub(root, "domain_access_rules"), "domain_rule")
    _domains(rule, domain_id)
    for tag, value in GOVERNANCE.items():
        _sub(rule, tag, value)
    topic_rule = _sub(_sub(rule, "topic_access_rules"), "topic_rule")
    _sub(topic_rule, "topic_expression", "*")
    for tag, value in TOPIC_RULE.items():
        _sub(topic_rule, tag, value)
    return _text(root)


def permissions_xml(policy: ET.Element, enclave: str, domain_id: int, not_before: str, not_after: str) -> str:
    """The permissions document of one enclave (its certificate's subject is ``CN=<enclave>``)."""
    rules = enclave_rules(policy, enclave)
    root = _dds_root("permissions")
    grant = _sub(_sub(root, "permissions"), "grant")
    grant.set("name", enclave)
    _sub(grant, "subject_name", f"CN={enclave}")
    validity = _sub(grant, "validity")
    _sub(validity, "not_before", not_before)
    _sub(validity, "not_after", not_after)
    for publish, subscribe in ((rules.publish, rules.subscribe), ((ROS_DISCOVERY_TOPIC,), (ROS_DISCOVERY_TOPIC,))):
        rule = _sub(grant, "allow_rule")
        _domains(rule, domain_id)
        for tag, topics in (("publish", publish), ("subscribe", subscribe)):
            if topics:
                listed = _sub(_sub(rule, tag), "topics")
                for topic in topics:
                    _sub(listed, "topic", topic)
    _sub(grant, "default", "DENY")
    return _text(root)


def main(argv: list[str] | None = None) -> int:
    """Command line: print the enclaves, the governance or one enclave's permissions."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_enclaves = sub.add_parser("enclaves", help="the policy's enclave paths, one a line")
    p_enclaves.add_argument("policy")
    p_gov = sub.add_parser("governance", help="governance.xml")
    p_gov.add_argument("--domain", type=int, required=True)
    p_perm = sub.add_parser("permissions", help="one enclave's permissions.xml")
    p_perm.add_argument("policy")
    p_perm.add_argument("enclave")
    p_perm.add_argument("--domain", type=int, required=True)
    p_perm.add_argument("--not-before", required=True, help="ISO date-time, UTC (the certificate's notBefore)")
    p_perm.add_argument("--not-after", required=True, help="ISO date-time, UTC (the certificate's notAfter)")
    args = parser.parse_args(argv)
    try:
        if args.command == "enclaves":
            print("\n".join(e.get("path", "") for e in load_policy(args.policy).iter("enclave")))
        elif args.command == "governance":
            sys.stdout.write(governance_xml(args.domain))
        else:
            sys.stdout.write(permissions_xml(load_policy(args.policy), args.enclave, args.domain,
                                             args.not_before, args.not_after))
    except (ValueError, OSError, ET.ParseError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
