"""Who may do what on a run's router: Zenoh access control and credentials, derived from ``pcm_lib.topics``.

Every access-control rule names the keys of one run (``pcm/<run>/...``, never
``pcm/*``), so a credential is good for one run only.  Each user may publish
exactly the keys ``topics.senders_of`` gives it, its status and its liveliness
token; it may hear what its service subscribes to and nothing else:

- ``world``: publishes the world state, the robots' commands, heartbeat and
  stop; hears every agent's move, every status (a person's page that is not
  open yet holds the deadline) and the physical bodies' poses and outcomes.
- ``perception``: publishes each agent's observation; hears the world state.
- ``recorder``: hears everything of the run; publishes only its status and token.
- ``launcher``: hears the world state, moves, valences, diagnostics, minds and
  statuses (its table and summary, whose check of the records reads the minds'
  records); publishes its status and token.
- each agent ``<id>`` (a mind or a person in its place): publishes its move,
  valence, diagnostics and mind; hears its own observation and every valence.
- each gateway ``gateway-<body>``: publishes its body's pose and outcomes; hears
  its body's commands and valence, the heartbeat, both stops and the world state.
- ``view``: a spectator; hears the world state, moves, valences, diagnostics and
  minds and publishes nothing at all.
- ``estop``: publishes the emergency stop ``pcm/estop`` and nothing else.

Every user but ``estop`` may watch the run's liveliness tokens; the launcher
may also query them.  A publisher is also told which subscriptions of its run
exist (egress ``declare_subscriber`` on ``pcm/<run>/**``): Zenoh's publishers
filter on the writer's side, and without that answer a declared publisher drops
every sample after its first.  Zenoh checks a declaration against the rules by
inclusion, so the rule must include the subscriptions' own key expressions
(``pcm/<run>/**``, ``agent/*/move``), not just the publisher's keys; what a user
learns from it is which key expressions of its run are subscribed to.  The router is the enforcement point; a client without
a valid user and password is refused when it opens its session.

Credentials are never on a command line: a process is given the path of a
credentials file (one ``user:password`` line, mode 0600), which
``read_credentials`` reads and checks.
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from pcm_lib import topics

LAUNCHER_USER = "launcher"
INFRA_USERS = ("world", "perception", "recorder", LAUNCHER_USER)
VIEW_USER = "view"
ESTOP_USER = "estop"
#: environment variable a service reads its password from when it is given ``--user`` and no file
PASSWORD_ENV = "PCM_PASSWORD"


class CredentialsError(ValueError):
    """A credentials file that is missing, unreadable, open to others or malformed."""


def run_users(agents: list[str], robots: list[str] = ()) -> list[str]:
    """Every user of a run: the infrastructure, each agent, each gateway, the spectator and the estop."""
    return [*INFRA_USERS, *map(topics.check_id, agents), *(topics.gateway(b) for b in robots), VIEW_USER, ESTOP_USER]


def service_user(kind: str, agent: str | None = None) -> str:
    """The router user a service of kind ``kind`` (``pcm run --service``) authenticates as."""
    if kind in ("agent", "human"):
        return topics.check_id(agent or "")
    return topics.gateway(agent or "") if kind == "gateway" else kind


def _rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


def user_rights(run_id: str, user: str, agents: list[str], robots: list[str] = ()) -> tuple[list[str], list[str]]:
    """(keys ``user`` may publish, keys it may subscribe to) in run ``run_id``."""
    r = topics.check_id(run_id)
    own = [topics.status(r, user), topics.alive(r, user)] if user != ESTOP_USER else []
    if user == "world":
        pubs = [topics.world_state(r), topics.robot_heartbeat(r), topics.robot_stop(r),
                *(topics.robot_command(r, b) for b in robots)]
        subs = [topics.all_moves(r), f"{topics.root(r)}/status/*",  # statuses: a person's page still opening
                *(k for b in robots for k in (topics.robot_pose(r, b), topics.robot_outcome(r, b)))]
    elif user == "perception":
        pubs, subs = [topics.observation(r, a) for a in agents], [topics.world_state(r)]
    elif user == "recorder":
        pubs, subs = [], [topics.everything(r)]
    elif user == "launcher":
        pubs = []
        subs = [topics.world_state(r), topics.all_moves(r), topics.all_valences(r), f"{topics.root(r)}/agent/*/diagnostics",
                topics.all_minds(r), f"{topics.root(r)}/status/*"]
    elif user == VIEW_USER:
        own, pubs = [], []
        subs = [topics.world_state(r), topics.all_moves(r), topics.all_valences(r),
                f"{topics.root(r)}/agent/*/diagnostics", topics.all_minds(r)]
    elif user == ESTOP_USER:
        pubs, subs = [topics.ESTOP], []
    elif user in agents:
        pubs = [topics.move(r, user), topics.valence(r, user), topics.diagnostics(r, user),
                topics.mind(r, user)]  # not its observation
        subs = topics.agent_subscriptions(r, user)
    elif user in (topics.gateway(b) for b in robots):
        body = user.removeprefix("gateway-")
        pubs = [topics.robot_pose(r, body), topics.robot_outcome(r, body)]
        subs = topics.gateway_subscriptions(r, [body]) + [topics.world_state(r)]
    else:
        raise ValueError(f"no user {user!r} in run {run_id!r}")
    return pubs + own, subs


def router_acl(run_id: str, agents: list[str], robots: list[str] = ()) -> dict:
    """The ``access_control`` block of the router's configuration for one run; ``robots``: bodies with a gateway."""
    r = topics.check_id(run_id)
    rules, subjects, policies = [], [], []
    for user in run_users(agents, robots):
        pubs, subs = user_rights(r, user, agents, robots)
        mine = []
        if pubs:
            rules.append(_rule(f"{user}-publish", "ingress", ["put"], pubs))
            # the router's answer to a publisher's interest: which subscriptions match its keys.  The
            # rule must include each subscription's key expression (pcm/<run>/**, agent/*/move...), not
            # only the publisher's keys: so the run's whole key space (the estop: its key)
            rules.append(_rule(f"{user}-matching", "egress", ["declare_subscriber"],
                               [topics.ESTOP] if user == ESTOP_USER else [topics.everything(r)]))
            mine += [f"{user}-publish", f"{user}-matching"]
        if user != ESTOP_USER and user != VIEW_USER:
            rules.append(_rule(f"{user}-token", "ingress", ["liveliness_token"], [topics.alive(r, user)]))
            mine.append(f"{user}-token")
        if subs:
            rules.append(_rule(f"{user}-subscribe", "ingress", ["declare_subscriber"], subs))
            rules.append(_rule(f"{user}-receive", "egress", ["put"], subs))
            mine += [f"{user}-subscribe", f"{user}-receive"]
        if user != ESTOP_USER:
            watch = ["declare_liveliness_subscriber"] + (["liveliness_query"] if user == "launcher" else [])
            rules.append(_rule(f"{user}-watch", "ingress", watch, [topics.all_alive(r)]))
            rules.append(_rule(f"{user}-tokens", "egress", ["liveliness_token"], [topics.all_alive(r)]))
            mine += [f"{user}-watch", f"{user}-tokens"]
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"rules": mine, "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def new_passwords(users: list[str]) -> dict[str, str]:
    """A fresh random password (144 bits) for each user."""
    return {u: secrets.token_urlsafe(18) for u in users}


def credentials_text(passwords: dict[str, str]) -> str:
    """The router's user-password dictionary: one ``user:password`` a line."""
    for user, pw in passwords.items():
        if ":" in user or "\n" in user + pw or not pw:
            raise ValueError(f"bad credential for {user!r}")
    return "".join(f"{u}:{p}\n" for u, p in passwords.items())


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` to a file only its owner can read (0600), created so from the start."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(text)
    return path


def write_credentials(directory: Path, passwords: dict[str, str]) -> dict[str, Path]:
    """One 0600 file per user in ``directory`` (made 0700), plus ``router.txt``: the router's dictionary."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    files = {u: write_private(directory / u, credentials_text({u: p})) for u, p in passwords.items()}
    files["router"] = write_private(directory / "router.txt", credentials_text(passwords))
    return files


def read_credentials(path: str | Path, user: str | None = None) -> tuple[str, str]:
    """(user, password) from a credentials file: one ``user:password`` line, or a dictionary of
    several from which ``user`` is taken.  The file must not be readable by group or others."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as exc:
        raise CredentialsError(f"--credentials {path}: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CredentialsError(f"--credentials {path}: readable by others (mode {stat.S_IMODE(mode):o}): chmod 600 it")
    pairs = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        u, sep, pw = line.partition(":")
        if not sep or not u or not pw:
            raise CredentialsError(f"--credentials {path}: line {n} is not user:password")
        pairs[u] = pw
    if not pairs:
        raise CredentialsError(f"--credentials {path}: no user:password line")
    if user is None:
        if len(pairs) > 1:
            raise CredentialsError(f"--credentials {path}: holds {len(pairs)} users; say which with --user")
        user = next(iter(pairs))
    if user not in pairs:
        raise CredentialsError(f"--credentials {path}: no password for user {user!r}")
    return user, pairs[user]


def dictionary_users(path: str | Path) -> list[str]:
    """The users a credentials file holds passwords for."""
    try:
        return list(_lines(path))
    except OSError as exc:
        raise CredentialsError(f"--credentials {path}: {exc.strerror}") from None


def client_credentials(user: str | None, credentials: str | Path | None,
                       default_user: str | None = None) -> dict[str, str | None]:
    """``user``/``password`` arguments of ``bus.zenoh_config`` from ``--user`` / ``--credentials FILE`` /
    ``$PCM_PASSWORD``; both None (an anonymous client) when neither option is given.  A file of
    several users gives ``user``'s line, else ``default_user``'s."""
    if credentials is not None:
        if user is None and len(dictionary_users(credentials)) > 1:
            user = default_user
        u, pw = read_credentials(credentials, user)
        return {"user": u, "password": pw}
    if user is not None:
        pw = os.environ.get(PASSWORD_ENV)
        if not pw:
            raise CredentialsError(f"--user {user}: give --credentials FILE or set {PASSWORD_ENV}")
        return {"user": user, "password": pw}
    return {"user": None, "password": None}


class RunCredentials:
    """The credentials of one run: a 0700 directory of 0600 files, one per user, and the router's
    dictionary.  ``file(user)`` is what a process of the run is given (``--credentials``)."""

    def __init__(self, directory: Path, passwords: dict[str, str]):
        self.directory = Path(directory)
        self.passwords = dict(passwords)
        self.files = write_credentials(self.directory, self.passwords)

    @classmethod
    def generate(cls, directory: Path, agents: list[str], robots: list[str] = ()) -> "RunCredentials":
        """Fresh random passwords for every user of a run."""
        return cls(directory, new_passwords(run_users(agents, robots)))

    @classmethod
    def from_dictionary(cls, directory: Path, dictionary: str | Path) -> "RunCredentials":
        """Per-user files from a router dictionary (``user:password`` lines) that holds several users."""
        users = dictionary_users(dictionary)
        read_credentials(dictionary, users[0] if users else None)  # checks its mode and format
        return cls(directory, _lines(dictionary))

    def file(self, user: str) -> Path | None:
        return self.files.get(user) if user in self.passwords else None

    def client(self, user: str) -> dict[str, str | None]:
        """``user``/``password`` keyword arguments of ``bus.zenoh_config`` (both None if unknown)."""
        return {"user": user, "password": self.passwords[user]} if user in self.passwords else \
            {"user": None, "password": None}

    def remove(self) -> None:
        """Delete the files (once the router is closed the passwords are worthless anyway)."""
        for path in self.files.values():
            path.unlink(missing_ok=True)
        try:
            self.directory.rmdir()
        except OSError:
            pass


def _lines(path: str | Path) -> dict[str, str]:
    out = {}
    for line in Path(path).read_text().splitlines():
        u, sep, pw = line.partition(":")
        if sep and u and pw:
            out[u] = pw
    return out


def run_router_config(listen: str, run_id: str, agents: list[str], robots: list[str], dictionary: Path):
    """The embedded router of a run, as a ``zenoh.Config``: authentication and this run's ACL."""
    import json

    from .bus import zenoh_config

    cfg = zenoh_config(listen=listen, mode="router")
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary)))
    cfg.insert_json5("access_control", json.dumps(router_acl(run_id, agents, robots)))
    return cfg


def router_config(run_id: str, agents: list[str], listen: str = "tcp/0.0.0.0:7447",
                  credentials_path: str = "/etc/zenoh/credentials.txt", robots: list[str] = ()) -> dict:
    """A complete zenohd configuration for one run: router mode, user-password auth, access control."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": credentials_path}}},
        "access_control": router_acl(run_id, agents, robots=robots),
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m services.runtime.security --run-id RUN --agents agent1 agent2 --out DIR``: router config + fresh credentials."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--run-id", required=True, help="the run the credentials are good for")
    ap.add_argument("--agents", nargs="+", required=True)
    ap.add_argument("--robots", nargs="*", default=[], metavar="BODY", help="bodies driven by a gateway")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        topics.check_id(args.run_id)
        for a in [*args.agents, *args.robots]:
            topics.check_id(a)
    except ValueError as exc:
        ap.error(str(exc))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "router.json5").write_text(json.dumps(router_config(args.run_id, args.agents, robots=args.robots),
                                                 indent=2) + "\n")
    pws = new_passwords(run_users(args.agents, args.robots))
    write_credentials(out / "credentials", pws)
    (out / "credentials" / "router.txt").replace(out / "credentials.txt")
    print(f"wrote {out / 'router.json5'}, {out / 'credentials.txt'} (the router's dictionary) and one file per user "
          f"in {out / 'credentials'}/ (all 0600: keep them private)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
