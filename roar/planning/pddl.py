"""Classical PDDL for a knowledge-level task (the K/KN compilation), and an external check with unified-planning.

Every predicate p becomes two PDDL predicates: ``k_p`` (p is known true) and
``kn_p`` (p is known false); unknown is neither. K(p) in a precondition is
(k_p ...), K(!p) is (kn_p ...); add(Kf, p) adds k_p and deletes kn_p;
add(Kf, !p) the reverse; del(Kf, l) deletes only. unified-planning's
sequential plan validator then checks ROAR's plans, and pyperplan plans the
same task independently.
"""

from __future__ import annotations

from dataclasses import dataclass

from roar.planning.model import Domain, Effect, Literal, Problem, Step


def _atom(literal: Literal, known: bool | None = None) -> str:
    prefix = "k" if (literal.positive if known is None else known) else "kn"
    args = " ".join(a.lower() for a in literal.args)
    return f"({prefix}_{literal.predicate.lower()}{' ' + args if args else ''})"


def _effects(effect: Effect) -> list[str]:
    lit = effect.literal
    if effect.op == "add":
        return [_atom(lit), f"(not {_atom(lit, not lit.positive)})"]
    return [f"(not {_atom(lit)})"]


def predicates(domain: Domain, problem: Problem) -> dict[str, int]:
    found: dict[str, int] = {}
    literals = [*problem.init, *problem.goal]
    for action in domain.actions:
        literals += [*action.preconds, *(e.literal for e in action.effects)]
    for lit in literals:
        found.setdefault(lit.predicate.lower(), len(lit.args))
    return found


def domain_pddl(domain: Domain, problem: Problem, name: str = "roar") -> str:
    declared = []
    for predicate, arity in sorted(predicates(domain, problem).items()):
        params = " ".join(f"?x{i}" for i in range(arity))
        declared += [f"(k_{predicate} {params})".replace(" )", ")"), f"(kn_{predicate} {params})".replace(" )", ")")]
    actions = []
    for action in domain.actions:
        params = " ".join(p.lower() for p in action.params)
        pre = " ".join(_atom(p) for p in action.preconds)
        eff = " ".join(e for effect in action.effects for e in _effects(effect))
        actions.append(
            f"  (:action {action.name.lower()}\n    :parameters ({params})\n"
            f"    :precondition (and {pre})\n    :effect (and {eff}))"
        )
    return (
        f"(define (domain {name})\n  (:requirements :strips)\n  (:predicates {' '.join(declared)})\n"
        + "\n".join(actions)
        + ")\n"
    )


def problem_pddl(problem: Problem, name: str = "roar") -> str:
    objects = " ".join(o.lower() for o in problem.objects)
    init = " ".join(_atom(lit) for lit in problem.init)
    goal = " ".join(_atom(lit) for lit in problem.goal)
    return (
        f"(define (problem {problem.name.lower()})\n  (:domain {name})\n  (:objects {objects})\n"
        f"  (:init {init})\n  (:goal (and {goal})))\n"
    )


@dataclass(frozen=True)
class ExternalCheck:
    valid: bool  # unified-planning's sequential plan validator accepts our plan
    reason: str
    external_length: int | None  # length of pyperplan's plan for the same task (None: it found none)


def check_with_unified_planning(domain: Domain, problem: Problem, steps: list[Step]) -> ExternalCheck:
    """Validate ``steps`` with unified-planning and let pyperplan solve the same task."""
    from unified_planning.engines import ValidationResultStatus
    from unified_planning.io import PDDLReader
    from unified_planning.plans import ActionInstance, SequentialPlan
    from unified_planning.shortcuts import OneshotPlanner, PlanValidator, get_environment

    get_environment().credits_stream = None
    task = PDDLReader().parse_problem_string(domain_pddl(domain, problem), problem_pddl(problem))
    plan = SequentialPlan(
        [ActionInstance(task.action(s.action.lower()), [task.object(a.lower()) for a in s.args]) for s in steps]
    )
    with PlanValidator(name="sequential_plan_validator") as validator:
        result = validator.validate(task, plan)
    with OneshotPlanner(name="pyperplan") as planner:
        solved = planner.solve(task)
    length = len(solved.plan.actions) if solved.plan is not None else None
    reason = str(result.reason) if hasattr(result, "reason") else result.status.name
    return ExternalCheck(result.status == ValidationResultStatus.VALID, reason, length)
