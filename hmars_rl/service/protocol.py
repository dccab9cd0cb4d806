"""The messages of ``hmars serve``, both directions, as pydantic models (docs/SERVICE.md).

Every message is one JSON object with a ``type``. A client sends ``open``, ``tick``,
``configure``, ``resume`` and ``close`` (:data:`ClientMessage`); the service answers each with
``opened``, ``ticked``, ``configured``, ``resumed``, ``closed`` or ``error``
(:data:`ServerMessage`). Unknown fields are refused (``extra="forbid"``) and values are not
coerced (``strict``: ``"3"`` is not a number). :func:`client_schema` and :func:`server_schema`
are the JSON Schemas of version :data:`PROTOCOL_VERSION`; ``docs/service_client.schema.json``
and ``docs/service_server.schema.json`` are those written out (a test keeps them equal). Bump
the version when a field changes meaning or a required field is added. Cells are
``[row, col]``, row 0 at the top, as in the guidance message.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from hmars_rl.guidance.message import SCHEMA_ID as GUIDANCE_SCHEMA_ID

PROTOCOL_VERSION = "1.0"
CLIENT_SCHEMA_ID = "urn:hmars-rl:service-client:1"
SERVER_SCHEMA_ID = "urn:hmars-rl:service-server:1"

#: The planners a session may name (``learned`` needs ``checkpoint`` or ``exported``).
SESSION_PLANNERS = ("hmars", "mars", "greedy", "learned")
#: The ``code`` of an error reply.
ERROR_CODES = ("malformed", "too_large", "invalid", "unknown_session", "session_exists", "bad_move",
               "stale_tick", "session_over", "busy", "internal")

SessionId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$", description="session id (letters, digits, _ . -)")]
RequestId = Annotated[Optional[str], Field(default=None, max_length=64,
                                           description="echoed in the reply, to match replies to requests")]
Cell = Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2, description="[row, col]")]
HumanName = Annotated[str, Field(pattern=r"^human_[0-9]+$")]
Modality = Literal["prescriptive", "descriptive", "both", "dynamic"]
HeatmapType = Annotated[int, Field(ge=1, le=4, description="1 state PMF, 2 regional, 3 local PMF, 4 dynamic")]


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


# ------------------------------------------------------------------------------ client -> service


class MapSpec(Message):
    """The map of a session: a name on the service's maps path, or an occupancy grid."""

    name: Optional[str] = Field(None, max_length=256, description="a named map (e.g. Boston_0_256) on the maps path")
    grid: Optional[list[str]] = Field(None, min_length=2, description="rows of an ASCII grid: '.' free, '@' or 'T' blocked")
    cell_size_m: float = Field(3.0, gt=0, le=1000, description="edge of one cell in metres")
    connectivity: Optional[Literal[4, 8]] = Field(None, description="4 or 8; null: the service's simulator config")


class TeamSpec(Message):
    drones: int = Field(2, ge=0, le=16, description="drones the service moves")
    humans: int = Field(2, ge=1, le=8, description="humans the client moves (human_0, human_1, ...)")


class StreamSpec(Message):
    """One human's guidance stream (defaults: the service's guidance config)."""

    human: HumanName
    modality: Optional[Modality] = None
    heatmap: Optional[HeatmapType] = None
    hysteresis: Optional[bool] = Field(None, description="keep a recommendation until a better one clears the margin")


class OpenMessage(Message):
    """Start a session; the reply (``opened``) carries the first guidance."""

    type: Literal["open"]
    id: RequestId = None
    session: Optional[SessionId] = Field(None, description="the session's id; null: the service picks one")
    map: MapSpec
    team: TeamSpec = TeamSpec()
    planner: Literal[SESSION_PLANNERS] = "hmars"  # type: ignore[valid-type]
    checkpoint: Optional[str] = Field(None, max_length=1024, description="planner learned: a checkpoint path on the service's machine")
    exported: Optional[str] = Field(None, max_length=1024,
                                    description="planner learned, instead of checkpoint: an export folder (hmars export) "
                                                "on the service's machine, whose ONNX models then act")
    streams: list[StreamSpec] = Field([], max_length=8)
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the mines, the sensor noise and the start cells")
    max_steps: Optional[int] = Field(None, ge=1, le=100_000, description="ticks before the episode is truncated")
    start_cells: Optional[list[Cell]] = Field(None, max_length=24, description="[row, col] per agent, drones first")
    heatmap_encoding: Literal["json", "packed"] = Field(
        "json", description="packed: heatmap entries as base64 arrays (heatmap.packed, guidance schema 1.1), "
                            "not JSON lists")


class HumanInput(Message):
    position: Cell = Field(description="where the human stands after this tick's move")
    action: Literal["move", "defuse"] = Field("move", description="defuse: work on a mine in range, standing still")


class TickMessage(Message):
    """The humans' moves of one step; the service steps the simulator and answers ``ticked``."""

    type: Literal["tick"]
    id: RequestId = None
    session: SessionId
    t: int = Field(ge=0, description="the step these moves start from: the t of the last reply")
    humans: dict[HumanName, HumanInput] = Field(description="every human of the session")


class ConfigureMessage(Message):
    """Change one human's stream from the next tick on (conditions 1-3, dynamic switching)."""

    type: Literal["configure"]
    id: RequestId = None
    session: SessionId
    human: HumanName
    modality: Optional[Modality] = None
    heatmap: Optional[HeatmapType] = None
    hysteresis: Optional[bool] = None


class ResumeMessage(Message):
    """Ask where a session stands (after a reconnect or a restart): the last reply again."""

    type: Literal["resume"]
    id: RequestId = None
    session: SessionId


class CloseMessage(Message):
    type: Literal["close"]
    id: RequestId = None
    session: SessionId


ClientMessage = Annotated[Union[OpenMessage, TickMessage, ConfigureMessage, ResumeMessage, CloseMessage],
                          Field(discriminator="type")]
CLIENT_ADAPTER: TypeAdapter = TypeAdapter(ClientMessage)


# ------------------------------------------------------------------------------ service -> client


class AgentState(Message):
    name: str
    group: Literal["drones", "humans"]
    position: Cell
    action: int = Field(ge=0, description="the simulator action just executed (0 stay, 1.. moves, last defuse)")


class MineState(Message):
    cell: Cell
    defused: bool


class MapInfo(Message):
    name: str
    height: int
    width: int
    cell_size_m: float
    connectivity: Literal[4, 8]
    free_cells: int
    regions: int
    defuse_action: int = Field(description="the action index of defuse (moves are 0 .. defuse_action - 1)")


#: pydantic resolves every ``$ref`` it meets: the reference to the guidance schema (another
#: document) goes in under this key and becomes ``$ref`` once the schema is built.
_GUIDANCE_REF = "x-external-ref"

GuidanceByHuman = Annotated[dict[str, dict[str, Any]], Field(
    description="one guidance message per human", json_schema_extra={"additionalProperties": {_GUIDANCE_REF: GUIDANCE_SCHEMA_ID}})]


class StepState(Message):
    """Where a session stands after a step (or at the start): what the client draws."""

    session: str
    t: int = Field(ge=0, description="steps done; the next tick sends this t")
    agents: list[AgentState]
    mines: list[MineState] = Field(description="the confirmed mines")
    confirmed: int = Field(ge=0, description="mines confirmed so far")
    defused: int = Field(ge=0, description="mines defused so far")
    reward: float = Field(description="the team reward of the last step (0 at the start)")
    terminated: bool = Field(description="every mine defused: the session is over")
    truncated: bool = Field(description="max_steps reached: the session is over")
    guidance: GuidanceByHuman


class OpenedReply(StepState):
    type: Literal["opened"]
    id: RequestId = None
    protocol: Literal[PROTOCOL_VERSION]  # type: ignore[valid-type]
    map: MapInfo
    planner: str
    seed: int


class TickedReply(StepState):
    type: Literal["ticked"]
    id: RequestId = None
    replayed: bool = Field(False, description="the tick was a repeat of the last one: its reply again, nothing applied")


class ResumedReply(StepState):
    type: Literal["resumed"]
    id: RequestId = None


class ConfiguredReply(Message):
    type: Literal["configured"]
    id: RequestId = None
    session: str
    human: str
    modality: Modality
    heatmap: HeatmapType
    hysteresis: bool
    from_t: int = Field(description="the first step whose guidance follows the change")


class ClosedReply(Message):
    type: Literal["closed"]
    id: RequestId = None
    session: str
    t: int




class ErrorReply(Message):
    """A refused message: nothing was applied; the session and the connection go on."""

    type: Literal["error"]
    id: RequestId = None
    session: Optional[str] = None
    code: Literal[ERROR_CODES]  # type: ignore[valid-type]
    message: str = Field(description="one line naming the problem")


ServerMessage = Annotated[Union[OpenedReply, TickedReply, ResumedReply, ConfiguredReply, ClosedReply, ErrorReply],
                          Field(discriminator="type")]


def _external_refs(node: Any) -> Any:
    if isinstance(node, dict):
        return {("$ref" if k == _GUIDANCE_REF else k): _external_refs(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_external_refs(v) for v in node]
    return node


def _schema(adapter: TypeAdapter, schema_id: str, title: str, description: str) -> dict:
    body = _external_refs(adapter.json_schema(mode="validation"))
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": schema_id, "title": title,
            "description": description, "x-protocol-version": PROTOCOL_VERSION, **body}


def client_schema() -> dict:
    """The JSON Schema of what a client sends (version :data:`PROTOCOL_VERSION`)."""
    return _schema(CLIENT_ADAPTER, CLIENT_SCHEMA_ID, "hmars serve: client to service",
                   "One message a study simulator sends to hmars serve (docs/SERVICE.md).")


def server_schema() -> dict:
    """The JSON Schema of what the service answers (version :data:`PROTOCOL_VERSION`)."""
    return _schema(TypeAdapter(ServerMessage), SERVER_SCHEMA_ID, "hmars serve: service to client",
                   "One message hmars serve answers (docs/SERVICE.md); guidance messages follow "
                   f"{GUIDANCE_SCHEMA_ID} (docs/guidance_message.schema.json).")
