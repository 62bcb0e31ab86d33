"""Pieces the commands share: the rig argument, the --connect option, the client sessions.

Every command that works on one rig takes it the same way: a positional `RIG` (the first
argument of the command, or of its verb) or `--rig FILE`, before or after the verb. Nothing
heavy is imported here at module level (no zenoh, no pint): building the parser of
`hilmesh --help` imports this module.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from typing import TYPE_CHECKING, Any, NamedTuple, cast

from hilmesh.errors import HilmeshError

if TYPE_CHECKING:
    import zenoh

    from hilmesh.rig import Rig

RIG_HELP = "rig TOML file"


def add_rig_options(
    parser: argparse.ArgumentParser, positional: bool = False, suppress: bool = False
) -> None:
    """`--rig FILE` and `--connect`; with `positional`, a leading `RIG` too (`rig_path` picks
    the one given). `suppress`: a verb's copy of options its command also has, so a value given
    before the verb is not overwritten by the verb's default."""
    default: Any = argparse.SUPPRESS if suppress else None
    if positional:
        parser.add_argument("rig_pos", nargs="?", metavar="RIG", default=default, help=RIG_HELP)
        parser.set_defaults(rig_positional=True)
    parser.add_argument(
        "--rig", metavar="FILE", default=default, help=f"{RIG_HELP} (instead of RIG)"
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=default,
        metavar="ENDPOINT",
        help="router endpoint (repeatable; default: the rig's [mesh] connect)",
    )


def rig_path(args: argparse.Namespace, required: bool = True) -> str | None:
    """The rig file named on the command line, positionally or with --rig (not both)."""
    pos, opt = getattr(args, "rig_pos", None), getattr(args, "rig", None)
    if pos is not None and opt is not None and pos != opt:
        raise HilmeshError(f"the rig is given twice ({pos} and --rig {opt}): give it once")
    path = opt if opt is not None else pos
    if path is None and required:
        how = "RIG or --rig FILE" if getattr(args, "rig_positional", False) else "--rig FILE"
        raise HilmeshError(f"no rig given: name the rig file ({how})")
    return path


def rig_from_words(args: argparse.Namespace, words: str) -> None:
    """For a command whose positionals are a list (`node RIG NODE...`): without --rig, the first
    of `args.<words>` is the rig file. Call before `rig_from_args`."""
    items = list(getattr(args, words) or [])
    if getattr(args, "rig", None) is None and getattr(args, "rig_pos", None) is None and items:
        args.rig_pos = items.pop(0)
        setattr(args, words, items)


def connect_of(args: argparse.Namespace) -> tuple[str, ...] | None:
    connect = getattr(args, "connect", None)
    return tuple(connect) if connect else None


def rig_from_args(args: argparse.Namespace) -> Rig:
    """Load and check the rig named on the command line (a broken rig fails here, at start)."""
    from hilmesh.rig import check, load_rig

    path = rig_path(args)
    assert path is not None
    rig = load_rig(path, connect=connect_of(args))
    check(rig)
    return rig


class RigRef(NamedTuple):
    """What an operator's tool needs of a rig to talk to it: its name, router and names.

    Read straight from the TOML, without units or ratings (pint, scipy and the component
    registry take a second to import, longer than a whole control request)."""

    name: str
    path: str
    connect: tuple[str, ...]
    bindings: tuple[str, ...]
    stations: tuple[str, ...]
    out_dir: str


def peek_rig(path: str, connect: tuple[str, ...] | None = None) -> RigRef:
    """A RigRef of the rig file `path`; `connect` overrides its router endpoints."""
    from hilmesh.configfile.check import string, strings, table
    from hilmesh.configfile.read import read_toml
    from hilmesh.errors import ConfigError
    from hilmesh.mesh.keys import InvalidKey, check_name

    data = read_toml(path, "rig file")

    def section(key: str) -> dict[str, Any]:
        return dict(table(data, key, path))

    try:
        name = check_name(section("rig").get("name"), "rig name")
    except InvalidKey as exc:
        raise ConfigError(path, str(exc), "rig.name") from None
    raw = section("mesh").get("connect", ["tcp/127.0.0.1:7447"])
    raw = strings(raw, path, "mesh.connect", "endpoint strings", one=True)
    out_dir = string(section("record").get("out_dir", "hilmesh-out"), path, "record.out_dir")
    return RigRef(
        name=name,
        path=path,
        connect=tuple(connect or raw),
        bindings=tuple(section("bindings")),
        stations=tuple(section("stations")),
        out_dir=out_dir,
    )


@contextmanager
def client_session(rig: Rig) -> Iterator[zenoh.Session]:
    """A daemon-like session to the rig's router (the rig's mode), closed on every exit path."""
    from hilmesh.mesh.config import session_config
    from hilmesh.mesh.session import open_session

    conf = session_config(**rig.session_args())
    with open_session(conf) as session:
        yield session


CLIENT_CONFIG_ENV = "HILMESH_ZENOH_CONFIG"
"""hilmesh.mesh.security.CLIENT_CONFIG_ENV (TLS, passwords), named here so that a session
without one does not import the security package (ssl, cryptography: a tenth of a second)."""


@contextmanager
def operator_session(connect: Sequence[str]) -> Iterator[zenoh.Session]:
    """The operator's session: a client straight to the router, whatever the rig's mode (a
    peer scouts for its peers before it answers; a client has nothing to wait for).

    Without `$HILMESH_ZENOH_CONFIG` it is opened directly; a refusal, or a client file, takes
    the daemons' way (`hilmesh.mesh.session.open_session`), which checks the endpoints and says
    which refusal it was."""
    import os

    import zenoh

    session = None
    if not os.environ.get(CLIENT_CONFIG_ENV):
        conf = zenoh.Config()
        try:
            conf.insert_json5("mode", '"client"')
            # (an endpoint that is no plain string fails here and takes the checked way below)
            conf.insert_json5("connect/endpoints", "[" + ",".join(f'"{e}"' for e in connect) + "]")
            conf.insert_json5("scouting/multicast/enabled", "false")
            session = zenoh.open(conf)
        except zenoh.ZError:
            session = None
    if session is None:
        from hilmesh.mesh.config import session_config
        from hilmesh.mesh.session import open_session

        with open_session(session_config("client", connect=connect)) as opened:
            yield opened
        return
    try:
        yield session
    finally:
        with suppress(zenoh.ZError):
            session.close()


class _AnyWord(Mapping[str, Any]):
    """The verbs of a sub-parsers action, as argparse checks them: any first word passes (the
    action itself tells a rig from a verb); lookups and listings are the verbs'."""

    def __init__(self, verbs: dict[str, Any]) -> None:
        self.verbs = verbs

    def __getitem__(self, key: str) -> Any:
        return self.verbs[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.verbs)

    def __len__(self) -> int:
        return len(self.verbs)

    def __contains__(self, key: object) -> bool:
        return True


class RigThenVerb(argparse._SubParsersAction):
    """Verbs that may follow a positional RIG: `hilmesh ctl RIG status` is `hilmesh ctl
    status --rig RIG`. A first word that is no verb is the rig; options between it and the verb
    move after the verb (each verb takes its command's options too)."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.choices = cast("dict[str, Any]", _AnyWord(self._name_parser_map))

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        words = list(values)
        if words and words[0] not in self._name_parser_map:
            verb = next((i for i, w in enumerate(words[1:], 1) if w in self._name_parser_map), 0)
            if verb == 0:
                known = ", ".join(self._name_parser_map)
                parser.error(f"no verb in {' '.join(words)!r} (verbs: {known}; RIG VERB ...)")
            namespace.rig_pos = words[0]
            words = [words[verb], *words[verb + 1 :], *words[1:verb]]
        super().__call__(parser, namespace, words, option_string)


class DefaultVerb(argparse._SubParsersAction):
    """Verbs of a command that is itself a verb: a first word that names no verb goes to the
    parser given as `default` (`hilmesh station RIG NAME` runs the daemon, `hilmesh station
    info RIG NAME` asks a running one)."""

    def __init__(self, *args: Any, default_parser: argparse.ArgumentParser, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.default_parser = default_parser
        self.choices = cast("dict[str, Any]", _AnyWord(self._name_parser_map))

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        words = list(values)
        if words and words[0] in self._name_parser_map:
            super().__call__(parser, namespace, words, option_string)
            return
        sub, extra = self.default_parser.parse_known_args(words, None)
        for key, value in vars(sub).items():
            setattr(namespace, key, value)
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
