"""The PKS notation of the seed's Figure 3.6, parsed with lark into the typed model.

Domain::

    action cut(?obj, ?with, ?on){
        preconds: K(cutObj(?obj)) & K(on(?obj, ?on)) & K(!cut(?obj)) & K(cutWith(?with)) & K(cutOn(?on))
        effects: add(Kf, cut(?obj))
    }

Problem::

    problem salad {
        objects: hand, table, board, knife, cucumber
        init: K(on(cucumber, table)) & K(!cut(cucumber)) & K(cutObj(cucumber))
        goal: K(cut(cucumber))
    }

``#`` and ``//`` start comments. Errors name the line and column.
"""

from __future__ import annotations

from pathlib import Path

from lark import Lark, Token, Transformer, UnexpectedInput

from roar.planning.model import Action, Domain, Effect, Literal, Problem

GRAMMAR = r"""
domain: action+
problem: "problem" NAME "{" "objects" ":" names "init" ":" conj "goal" ":" conj "}"
action: "action" NAME "(" [vars] ")" "{" "preconds" ":" conj "effects" ":" effects "}"
vars: VAR ("," VAR)*
names: NAME ("," NAME)*
conj: knowledge ("&" knowledge)*
knowledge: "K" "(" literal ")"
literal: NEG? NAME "(" [terms] ")"
terms: term ("," term)*
?term: VAR | NAME
effects: effect ("," effect)*
effect: OP "(" "Kf" "," literal ")"
OP: "add" | "del"
NEG: "!"
VAR: /\?[A-Za-z_][A-Za-z0-9_\-]*/
NAME: /(?!K\()[A-Za-z_][A-Za-z0-9_\-]*/
COMMENT: /(#|\/\/)[^\n]*/
%import common.WS
%ignore WS
%ignore COMMENT
"""


class PlanningSyntaxError(ValueError):
    """A domain or problem text that does not parse; the message has line, column and context."""


class _Build(Transformer):
    def domain(self, actions):
        return Domain(tuple(actions))

    def problem(self, items):
        name, objects, init, goal = items
        return Problem(str(name), tuple(objects), tuple(init), tuple(goal))

    def action(self, items):
        name, params, preconds, effects = items
        return Action(str(name), tuple(params or ()), tuple(preconds), tuple(effects))

    def vars(self, items):
        return [str(v) for v in items]

    def names(self, items):
        return [str(v) for v in items]

    def conj(self, items):
        return list(items)

    def knowledge(self, items):
        return items[0]

    def literal(self, items):
        negative = isinstance(items[0], Token) and items[0].type == "NEG"
        name, terms = items[1:] if negative else items
        return Literal(str(name), tuple(terms or ()), not negative)

    def terms(self, items):
        return [str(t) for t in items]

    def effects(self, items):
        return list(items)

    def effect(self, items):
        op, literal = items
        return Effect(str(op), literal)


_DOMAIN = Lark(GRAMMAR, start="domain", parser="lalr", maybe_placeholders=True)
_PROBLEM = Lark(GRAMMAR, start="problem", parser="lalr", maybe_placeholders=True)


def _parse(parser: Lark, text: str, what: str):
    try:
        return _Build().transform(parser.parse(text))
    except UnexpectedInput as exc:
        context = exc.get_context(text).rstrip()
        raise PlanningSyntaxError(f"{what}: syntax error at line {exc.line}, column {exc.column}:\n{context}") from None


def parse_domain(text: str) -> Domain:
    domain = _parse(_DOMAIN, text, "domain")
    for action in domain.actions:
        free = {a for lit in action.preconds for a in lit.args if a.startswith("?")} | {
            a for e in action.effects for a in e.literal.args if a.startswith("?")
        }
        if undeclared := sorted(free - set(action.params)):
            raise PlanningSyntaxError(f"action {action.name}: undeclared parameter(s) {', '.join(undeclared)}")
    return domain


def parse_problem(text: str) -> Problem:
    problem = _parse(_PROBLEM, text, "problem")
    for lit in (*problem.init, *problem.goal):
        if variables := [a for a in lit.args if a.startswith("?")]:
            raise PlanningSyntaxError(f"problem {problem.name}: {lit} has variables ({', '.join(variables)})")
        if undeclared := [a for a in lit.args if a not in problem.objects]:
            raise PlanningSyntaxError(
                f"problem {problem.name}: {lit} names undeclared object(s) {', '.join(undeclared)} "
                f"(objects: {', '.join(problem.objects)})"
            )
    return problem


def load_domain(path: Path) -> Domain:
    return parse_domain(Path(path).read_text(encoding="utf-8"))


def load_problem(path: Path) -> Problem:
    return parse_problem(Path(path).read_text(encoding="utf-8"))
