"""Who may do what on a run's bus: the roles that log in to the world's router and the access-control
rules the router enforces on each (zenoh 1.x `access_control`, subjects by user name).

The world hosts the router, so its own session is not checked; every other process logs in with the
user name of its role and the password `swarm up` minted for that role into the run directory
(swarm.shell.runtime.RunDir: `bus-users.txt`, owner-only). A session without a known user and password
is refused before it can send anything.

Every role may receive everything of its run (the rules allow all egress): reading is not what needs
guarding, and the secrets that matter never travel in the open (a drone's key goes only to the agent
that asked, in its join reply; between hosts the link is TLS). What a role may *send* is limited:
  - agent:      commands, plans and paths of drones (the world checks *which* drone with the drone's
                key, swarm.protocol.auth), its `ready`/`leave` events, a join or path query, and an
                `alive/agent/<id>` token. It cannot publish states, control the run, answer joins or
                path queries, or pose as the world or a service.
  - planner:    answers path queries and its health query, its token.
  - recorder:   answers its health query, its token.
  - supervisor: everything of its run (it starts and stops it; `swarm add`/`ls`/`kill` use it too).
Messages the rules do not allow are dropped by the router (and never reach the world)."""

from __future__ import annotations

from swarm.core.choices import Role
from swarm.protocol import keys

AGENT, PLANNER, RECORDER, SUPERVISOR = Role.AGENT, Role.PLANNER, Role.RECORDER, Role.SUPERVISOR  # the logins
ROLES = (AGENT, PLANNER, RECORDER, SUPERVISOR)  # the user names of a run's bus, one per role

# What every role may send to read the bus: declare subscriptions and ask about liveliness.
_READ_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
_ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def _rule(rule_id: str, messages, flows, key_exprs) -> dict:
    return {"id": rule_id, "messages": list(messages), "flows": list(flows), "permission": "allow",
            "key_exprs": list(key_exprs)}


def role_rules(run_id: str) -> dict[str, list[dict]]:
    """For each role, the rules of what it may send into the router (ingress) on run `run_id`."""
    run = keys.run_prefix(run_id)
    agents = f"{run}/agents/*"
    return {
        AGENT: [
            _rule("agent-put", ["put"], ["ingress"],
                  [f"{agents}/command", f"{agents}/plan", f"{agents}/path", keys.events(run_id)]),
            _rule("agent-query", ["query"], ["ingress"], [keys.join(run_id), keys.planner(run_id)]),
            _rule("agent-token", ["liveliness_token"], ["ingress"], [keys.alive_role(run_id, AGENT)]),
        ],
        PLANNER: [
            _rule("planner-serve", ["declare_queryable", "reply"], ["ingress"],
                  [keys.planner(run_id), keys.health(run_id, PLANNER)]),
            _rule("planner-token", ["liveliness_token"], ["ingress"], [keys.alive(run_id, PLANNER)]),
        ],
        RECORDER: [
            _rule("recorder-token", ["liveliness_token"], ["ingress"], [keys.alive(run_id, RECORDER)]),
            _rule("recorder-health", ["declare_queryable", "reply"], ["ingress"], [keys.health(run_id, RECORDER)]),
        ],
        SUPERVISOR: [
            _rule("supervisor-all", _ALL_MESSAGES, ["ingress"], [keys.everything(run_id)]),
        ],
    }


# The most messages a second one session may put on each kind of key (or ask of each queryable): the
# router drops the rest before they reach anyone, so a flood from one sender costs the world and the
# services little, and the other sessions' messages are untouched. Zenoh's downsampling passes a
# session's message on a rule's keys only if its last one passed at least 1/rate s before, timed at
# the router's arrival (so two sent further apart can arrive together on a loaded machine): an agent
# sends one command and one plan per tick, a lockstep tick is a round trip through the agent's solve
# (over 0.4 ms), and realtime ticks are 21 ms apart, so 4000/s leaves room. (Replies are not limited: a
# planner answers many agents at once at the start.)
INGRESS_RATE_PER_S = {
    "command": 4000.0,
    "plan": 4000.0,
    "path": 200.0,
    "events": 2000.0,
    "join": 100.0,
    "planner": 100.0,
}


def ingress_rate_limits(run_id: str) -> list[dict]:
    """The router's `downsampling` configuration for run `run_id` (INGRESS_RATE_PER_S)."""
    agents = f"{keys.run_prefix(run_id)}/agents/*"
    key_of = {"command": f"{agents}/command", "plan": f"{agents}/plan", "path": f"{agents}/path",
              "events": keys.events(run_id), "join": keys.join(run_id), "planner": keys.planner(run_id)}
    return [{"id": "per-session-rates", "flows": ["ingress"], "messages": ["put", "query"],
             "rules": [{"key_expr": key_of[name], "freq": rate} for name, rate in INGRESS_RATE_PER_S.items()]}]


def access_control(run_id: str) -> dict:
    """The router's `access_control` configuration for run `run_id`: deny by default; every role
    logged in may read the run (egress of anything, ingress of subscriptions) and send what
    role_rules allows it. A session of no known role can do nothing (it cannot log in anyway)."""
    everything = keys.everything(run_id)
    rules = [
        _rule("read-egress", _ALL_MESSAGES, ["egress"], [everything]),
        _rule("read-ingress", _READ_MESSAGES, ["ingress"], [everything]),
    ]
    subjects, policies = [], []
    for role, sends in role_rules(run_id).items():
        rules.extend(sends)
        subjects.append({"id": f"role-{role}", "usernames": [role]})
        policies.append({"id": f"policy-{role}", "rules": ["read-egress", "read-ingress", *(r["id"] for r in sends)],
                         "subjects": [f"role-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
