"""Who may do what on a shared router: Zenoh access control derived from ``pcm_lib.topics``.

Each agent authenticates with its own user name and may publish only under its
own ``agent/<id>/`` keys, its status and its liveliness token, and may hear
only its own observation and every agent's valence.  A robot's gateway (user
``gateway-<body>``) may publish only its body's pose and outcomes, and hear its
body's commands and valence, the heartbeat, the stops and the world state.
User ``estop`` may only publish the emergency stop.  The infrastructure
(world, perception, recorder, launcher, views, replay) may do anything under ``pcm/``.
The router is the enforcement point: clients behind it cannot bypass it.
"""

from __future__ import annotations

from pcm_lib import topics

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]
INFRA_USERS = ("world", "perception", "recorder", "launcher", "view", "replay")


def router_acl(agents: list[str], infra_users: tuple[str, ...] = INFRA_USERS, robots: list[str] = ()) -> dict:
    """The ``access_control`` block of the router's configuration; ``robots``: bodies with a gateway."""
    rules, subjects, policies = [], [], []
    for b in robots:
        g = topics.gateway(b)
        hears = topics.gateway_subscriptions("*", [b]) + [topics.world_state("*")]
        rules.append({"id": f"{g}-publish", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put", "liveliness_token"],
                      "key_exprs": [topics.robot_pose("*", b), topics.robot_outcome("*", b), topics.status("*", g),
                                    topics.alive("*", g)]})
        rules.append({"id": f"{g}-subscribe", "permission": "allow", "flows": ["ingress"],
                      "messages": ["declare_subscriber"], "key_exprs": hears})
        rules.append({"id": f"{g}-receive", "permission": "allow", "flows": ["egress"], "messages": ["put"],
                      "key_exprs": hears})
        subjects.append({"id": g, "usernames": [g]})
        policies.append({"rules": [f"{g}-publish", f"{g}-subscribe", f"{g}-receive"], "subjects": [g]})
    if robots:
        rules.append({"id": "estop", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": [topics.ESTOP]})
        subjects.append({"id": "estop", "usernames": ["estop"]})
        policies.append({"rules": ["estop"], "subjects": ["estop"]})
    for a in agents:
        topics.check_id(a)
        rules.append({"id": f"{a}-publish", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put", "delete", "liveliness_token"],
                      "key_exprs": [topics.agent_root("*", a) + "/**", topics.status("*", a), topics.alive("*", a)]})
        rules.append({"id": f"{a}-subscribe", "permission": "allow", "flows": ["ingress"],
                      "messages": ["declare_subscriber"], "key_exprs": topics.agent_subscriptions("*", a)})
        rules.append({"id": f"{a}-receive", "permission": "allow", "flows": ["egress"],
                      "messages": ["put"], "key_exprs": topics.agent_subscriptions("*", a)})
        subjects.append({"id": a, "usernames": [a]})
        policies.append({"rules": [f"{a}-publish", f"{a}-subscribe", f"{a}-receive"], "subjects": [a]})
    rules.append({"id": "infrastructure", "permission": "allow", "messages": ALL_MESSAGES, "key_exprs": ["pcm/**"]})
    subjects.append({"id": "infrastructure", "usernames": list(infra_users)})
    policies.append({"rules": ["infrastructure"], "subjects": ["infrastructure"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def credentials_text(passwords: dict[str, str]) -> str:
    """The router's user-password dictionary file: one ``user:password`` a line."""
    for user, pw in passwords.items():
        if ":" in user or "\n" in user + pw:
            raise ValueError(f"bad credential for {user!r}")
    return "".join(f"{u}:{p}\n" for u, p in passwords.items())


def router_config(agents: list[str], listen: str = "tcp/0.0.0.0:7447",
                  credentials_path: str = "/etc/zenoh/credentials.txt", robots: list[str] = ()) -> dict:
    """A complete zenohd configuration: router mode, user-password auth, access control."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": "router", "password": "router",
                                          "dictionary_file": credentials_path}}},
        "access_control": router_acl(agents, robots=robots),
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m services.security --agents agent1 agent2 --out DIR``: router config + fresh credentials."""
    import argparse
    import json
    import secrets
    from pathlib import Path

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--agents", nargs="+", required=True)
    ap.add_argument("--robots", nargs="*", default=[], metavar="BODY", help="bodies driven by a gateway")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "router.json5").write_text(json.dumps(router_config(args.agents, robots=args.robots), indent=2) + "\n")
    users = [*args.agents, *INFRA_USERS, *(topics.gateway(b) for b in args.robots), *(["estop"] if args.robots else [])]
    pws = {u: secrets.token_urlsafe(18) for u in users}
    (out / "credentials.txt").write_text(credentials_text(pws))
    (out / "credentials.env").write_text("".join(f"{u.upper()}_PASSWORD={p}\n" for u, p in pws.items()))
    print(f"wrote {out / 'router.json5'}, credentials.txt and credentials.env (keep the last two private)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
