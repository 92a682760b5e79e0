"""Who may speak: Zenoh access control and per-process credentials for one mission.

Each process of a mission authenticates with a user name and password of its own
(Zenoh's ``transport/auth/usrpwd``): ``source``, ``shaper`` and ``agent-<robot>``. The node
they connect to (the launcher's session under ``uwmap run``, or ``uwmap router --access``)
holds the dictionary of passwords and refuses anyone else, and its access control
(``access_control``, default deny) lets each user do only what its part of the mission
needs (its ``Grant``): robot r puts only on ``modem/<r>/tx`` and ``agent/<r>/done`` and
hears only its own camera, rx and backlog; only the shaper puts on rx, backlog and stats;
only the source puts the clock, the frames and the truth. Everyone may follow the
liveliness tokens, but declares only its own.

The rules are checked where a message enters the enforcing node (``ingress``); anything
of the mission may leave it (``egress``) towards an authenticated user, as a user gets only
what it was allowed to subscribe to. They bind only traffic through that node: peers that
link up directly bypass it, so the processes connect as clients (``uwmap run`` does).

Building the configuration is pure (``grants``, ``acl_config``, ``client_config``,
``dictionary_text``); ``prepare_access`` writes it into a folder, secrets with mode 0600.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path

from uwmap.common.keys import SHAPER, SOURCE, MissionKeys, agent_process

SOURCE_USER = SOURCE
SHAPER_USER = SHAPER
EVERYONE = "everyone of the mission"  # the subject of the egress rule

# Zenoh's ACL message types, by the name a Grant gives them
MESSAGE_TYPES = {
    "put": "put",
    "subscribe": "declare_subscriber",
    "token": "liveliness_token",
    "watch": "declare_liveliness_subscriber",
    "ask": "liveliness_query",
    "serve": "declare_queryable",
    "answer": "reply",
    "query": "query",
}
ALL_MESSAGE_TYPES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)

ACL_FILE = "acl.json5"  # the access_control section, for the record (no secrets)
DICTIONARY_FILE = "dictionary.txt"  # user:password lines, for the enforcing node


def agent_user(robot: int) -> str:
    """The user name of robot ``robot``'s agent."""
    return f"agent-{robot}"


def users(robot_ids: Iterable[int]) -> list[str]:
    """Every user of a mission: the source, the shaper, one agent per robot."""
    return [SOURCE_USER, SHAPER_USER, *(agent_user(robot) for robot in robot_ids)]


@dataclass(frozen=True)
class Grant:
    """What one user may do, as the key expressions of each kind of message: ``put``,
    ``subscribe``, declare liveliness ``token``s, ``watch`` tokens (a liveliness
    subscriber), ``ask`` which tokens are up (a liveliness query), ``serve`` a queryable
    and ``answer`` its queries, ``query`` a queryable (a restarted agent asks the source
    and the shaper for the steps it missed)."""

    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()
    ask: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    answer: tuple[str, ...] = ()
    query: tuple[str, ...] = ()

    def by_message(self) -> dict[str, tuple[str, ...]]:
        """Zenoh's message type -> key expressions, the empty ones left out."""
        return {
            MESSAGE_TYPES[f.name]: getattr(self, f.name)
            for f in fields(self)
            if getattr(self, f.name)
        }


def grants(keys: MissionKeys, robot_ids: Iterable[int]) -> dict[str, Grant]:
    """Each user's grant (``users`` order): the keys its process publishes, subscribes to
    and declares, as ``keys.py`` lays them out, and no others."""
    robots = list(robot_ids)
    everyone_watches = (keys.alive_all,)
    result = {
        SOURCE_USER: Grant(
            put=(
                keys.clock,
                *(keys.camera(robot) for robot in robots),
                *(keys.truth(robot) for robot in robots),
            ),
            subscribe=(keys.agent_done_all,),
            token=(keys.alive(SOURCE),),
            watch=everyone_watches,
            ask=everyone_watches,
            serve=tuple(keys.camera_missed(robot) for robot in robots),
            answer=tuple(keys.camera_missed(robot) for robot in robots),
        ),
        SHAPER_USER: Grant(
            put=(
                *(keys.modem_rx(robot) for robot in robots),
                *(keys.modem_backlog(robot) for robot in robots),
                keys.modem_stats,
            ),
            subscribe=(
                keys.clock,
                keys.modem_tx_all,
                keys.agent_done_all,
                *(keys.truth(robot) for robot in robots),  # with link.propagation_delay
            ),
            token=(keys.alive(SHAPER),),
            watch=everyone_watches,
            ask=everyone_watches,
            serve=tuple(keys.modem_missed(robot) for robot in robots),
            answer=tuple(keys.modem_missed(robot) for robot in robots),
        ),
    }
    for robot in robots:
        result[agent_user(robot)] = Grant(
            put=(keys.modem_tx(robot), keys.agent_done(robot)),
            subscribe=(
                keys.clock,
                keys.camera(robot),
                keys.modem_rx(robot),
                keys.modem_backlog(robot),
            ),
            token=(keys.alive(agent_process(robot)), keys.claim(robot)),
            watch=everyone_watches,
            ask=(keys.alive_all, keys.claim_all),  # --robot auto looks before it claims
            query=(keys.camera_missed(robot), keys.modem_missed(robot)),
        )
    return result


def acl_config(keys: MissionKeys, robot_ids: Iterable[int]) -> dict:
    """Zenoh's ``access_control`` section for the mission: deny by default; per user, an
    ingress rule per kind of message it may send; one egress rule for the mission's keys."""
    user_grants = grants(keys, robot_ids)
    rules: list[dict] = []
    policies: list[dict] = []
    for user, grant in user_grants.items():
        ids = []
        for message, key_exprs in grant.by_message().items():
            ids.append(f"{user} {message}")
            rules.append(
                {
                    "id": ids[-1],
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": [message],
                    "key_exprs": list(key_exprs),
                }
            )
        policies.append({"rules": ids, "subjects": [user]})
    rules.append(
        {
            "id": "egress",
            "permission": "allow",
            "flows": ["egress"],
            "messages": list(ALL_MESSAGE_TYPES),
            "key_exprs": [keys.mission_all],
        }
    )
    policies.append({"rules": ["egress"], "subjects": [EVERYONE]})
    subjects = [{"id": user, "usernames": [user]} for user in user_grants]
    subjects.append({"id": EVERYONE, "usernames": list(user_grants)})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def new_password() -> str:
    """A random password (URL-safe characters: no colon, which the dictionary splits at)."""
    return secrets.token_urlsafe(24)


def client_config(user: str, password: str) -> dict:
    """The Zenoh configuration a process authenticates with (a ``--zenoh-config`` file)."""
    return {"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}


def dictionary_text(passwords: dict[str, str]) -> str:
    """Zenoh's ``dictionary_file``: one ``user:password`` line per user."""
    return "".join(f"{user}:{password}\n" for user, password in passwords.items())


def router_settings(acl: dict, dictionary: Path) -> tuple[tuple[str, str], ...]:
    """The Zenoh settings (``--cfg`` pairs) of the enforcing node."""
    return (
        ("access_control", json.dumps(acl)),
        ("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary))),
    )


# --- the folder ----------------------------------------------------------------------------


@dataclass(frozen=True)
class AccessFolder:
    """A folder of one mission's access control: ``<user>.json5`` per process (its
    credentials), ``dictionary.txt`` and ``acl.json5`` for the enforcing node."""

    path: Path
    users: tuple[str, ...]
    acl: dict

    def credentials(self, user: str) -> Path:
        return self.path / f"{user}.json5"

    @property
    def dictionary(self) -> Path:
        return self.path / DICTIONARY_FILE

    def router_settings(self) -> tuple[tuple[str, str], ...]:
        return router_settings(self.acl, self.dictionary.resolve())

    def remove_secrets(self) -> None:
        """Delete the passwords (the dictionary and every credentials file), keep the ACL."""
        for path in [self.dictionary, *(self.credentials(user) for user in self.users)]:
            path.unlink(missing_ok=True)


def prepare_access(
    folder: Path, keys: MissionKeys, robot_ids: Iterable[int], *, keep_existing: bool = False
) -> AccessFolder:
    """Write the mission's credentials (a new password per user, or with ``keep_existing``
    the one its file already holds), the dictionary and the ACL into ``folder`` (mode 0700;
    the secrets 0600)."""
    robots = list(robot_ids)
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    access = AccessFolder(folder, tuple(users(robots)), acl_config(keys, robots))
    passwords = {}
    for user in access.users:
        path = access.credentials(user)
        password = _stored_password(path, user) if keep_existing else None
        passwords[user] = password or new_password()
        if password is None:
            write_private(path, json.dumps(client_config(user, passwords[user]), indent=2) + "\n")
    write_private(access.dictionary, dictionary_text(passwords))
    (folder / ACL_FILE).write_text(json.dumps(access.acl, indent=2) + "\n", encoding="utf-8")
    return access


def _stored_password(path: Path, user: str) -> str | None:
    """The password a credentials file holds for ``user``, or None (no file, another user)."""
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))["transport"]["auth"]["usrpwd"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return stored.get("password") if stored.get("user") == user else None


def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` readable by its owner only (0600, even if it existed)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as file:
        os.fchmod(file.fileno(), 0o600)
        file.write(text)
