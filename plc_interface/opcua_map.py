"""The `[opcua]` section of the rig file: the OPC UA node map and the client's settings
(documented in docs/opcua.md).

Each node is given as an OPC UA node id or a browse path:
- a node id in the standard string form: `ns=3;s="DB_HIL"."hoist_setpoint"`, `ns=4;i=6012`,
  `nsu=urn:vendor:plc;s=GVL.x`; without `ns=`/`nsu=` (`s=HIL.heartbeat`) it lives in the
  namespace `namespace_uri`, whose index the link looks up at open (indexes change between
  server restarts and downloads; URIs do not);
- a browse path from the Objects folder, `/` separated browse names, each `N:Name` (namespace
  index) or `Name` (namespace `namespace_uri`): `/3:DataBlocksGlobal/3:DB_HIL/3:heartbeat`. The
  link resolves every path in one request at open.

The node names say what each node carries, not its type: the link reads each node's data type at
open (Float, Double, Int16, UInt16, Int32, UInt32...) and writes that type, so an S7 REAL, a
CODESYS LREAL and a TwinCAT INT all work without a type key.
"""

from __future__ import annotations

import re
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from planner.params import Section
from plc_interface.registers import EXTRA_INPUT_NAMES

# Bench -> PLC, in the order the link writes them (one Write request per cycle).
WRITE_NODES = ("hoist_setpoint", "crowd_setpoint", "control_word", "heartbeat")
# PLC -> bench, in the order the link reads them (one Read request per cycle).
READ_MEASURED = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N")
READ_WORDS = ("status_word", "fault_code", "heartbeat_echo", "cycle_counter")
READ_NODES = READ_MEASURED + READ_WORDS

SECURITY_POLICIES = ("Basic256Sha256", "Aes128Sha256RsaOaep", "Aes256Sha256RsaPss")

_NODE_ID = re.compile(r"^((ns=\d+|nsu=[^;]+);)?(i=\d+|s=.+|g=[0-9a-fA-F-]{36}|b=.+)$")


def check_node_ref(text: str) -> str:
    """A node id or browse path as the section accepts it (ValueError otherwise)."""
    if text.startswith("/"):
        if any(not part for part in text[1:].split("/")):
            raise ValueError(f"browse path {text!r} has an empty element")
        return text
    if not _NODE_ID.match(text):
        raise ValueError(f"{text!r} is neither a node id (ns=N;s=NAME, ns=N;i=NUMBER, s=NAME...) "
                         "nor a browse path (/N:Name/N:Name)")
    return text


NodeRef = Annotated[str, Field(min_length=1)]


class OpcUaMap(Section):
    """Node map, namespace, cycle mode, security and login of the OPC UA link."""

    namespace_uri: Annotated[str, Field(min_length=1)]
    mode: Literal["poll", "subscribe"] = "poll"
    publishing_interval_s: Annotated[float, Field(gt=0, le=10)] = 0.005
    setpoint_unit: Literal["mA", "uA", "counts"] = "mA"
    security_mode: Literal["None", "Sign", "SignAndEncrypt"] = "None"
    security_policy: Literal[SECURITY_POLICIES] = "Basic256Sha256"  # type: ignore[valid-type]
    certificate: str = ""
    private_key: str = ""
    server_certificate: str = ""
    application_uri: Annotated[str, Field(min_length=1)] = "urn:shovel-hil:bench"
    username: str = ""
    password_env: Annotated[str, Field(min_length=1)] = "HIL_OPCUA_PASSWORD"
    hoist_setpoint: NodeRef
    crowd_setpoint: NodeRef
    control_word: NodeRef
    heartbeat: NodeRef
    hoist_speed_rpm: NodeRef
    crowd_speed_rpm: NodeRef
    hoist_force_N: NodeRef
    crowd_force_N: NodeRef
    status_word: NodeRef
    fault_code: NodeRef
    heartbeat_echo: NodeRef
    cycle_counter: NodeRef
    extra_feedback: tuple[str, ...] = ()
    extra_feedback_prefix: str = "s=HIL."

    @field_validator(*WRITE_NODES, *READ_NODES)
    @classmethod
    def _node(cls, v: str) -> str:
        return check_node_ref(v)

    @model_validator(mode="after")
    def _consistent(self):
        unknown = [n for n in self.extra_feedback if n not in EXTRA_INPUT_NAMES]
        if unknown:
            raise ValueError(f"extra_feedback: unknown {unknown}; known: {', '.join(EXTRA_INPUT_NAMES)}")
        if len(set(self.extra_feedback)) != len(self.extra_feedback):
            raise ValueError("extra_feedback: a name is listed twice")
        for name in self.extra_feedback:
            check_node_ref(self.extra_node(name))
        refs = [(n, getattr(self, n)) for n in WRITE_NODES + READ_NODES]
        seen: dict[str, str] = {}
        for name, ref in refs:
            if ref in seen:
                raise ValueError(f"{name}: node {ref!r} is also {seen[ref]}")
            seen[ref] = name
        if (self.certificate == "") != (self.private_key == ""):
            raise ValueError("certificate and private_key: give both or neither")
        return self

    def extra_node(self, name: str) -> str:
        """Node reference of one extra feedback value (`extra_feedback_prefix` + its name)."""
        return f"{self.extra_feedback_prefix}{name}"

    def write_refs(self) -> list[tuple[str, str]]:
        return [(n, getattr(self, n)) for n in WRITE_NODES]

    def read_refs(self) -> list[tuple[str, str]]:
        return [(n, getattr(self, n)) for n in READ_NODES]
