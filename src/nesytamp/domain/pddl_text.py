"""Light text scans of a PDDL domain file that unified-planning's reader does not provide.

These never parse PDDL (unified-planning does that); they recover what the reader drops or
reports poorly: the file's own spelling of names (the reader lowercases them) and a clearer
diagnosis of two common mistakes (unbalanced parentheses, a misspelt requirement).
"""

from __future__ import annotations

import re

# Requirement flags defined by PDDL 1.2 - 3.1 (plus :hierarchy, which unified-planning reads).
# A flag outside this list is a typo; what this project can plan with is checked structurally
# after parsing (propositional actions, literal preconditions, unconditional effects).
PDDL_REQUIREMENTS = frozenset(
    {
        ":strips",
        ":typing",
        ":negative-preconditions",
        ":disjunctive-preconditions",
        ":equality",
        ":existential-preconditions",
        ":universal-preconditions",
        ":quantified-preconditions",
        ":conditional-effects",
        ":fluents",
        ":numeric-fluents",
        ":object-fluents",
        ":adl",
        ":durative-actions",
        ":duration-inequalities",
        ":continuous-effects",
        ":derived-predicates",
        ":timed-initial-literals",
        ":preferences",
        ":constraints",
        ":action-costs",
        ":hierarchy",
    }
)

_NAME = r"([^\s()]+)"


def strip_comments(text: str) -> str:
    """The text with every ``;`` comment blanked out, keeping line and column positions."""
    return re.sub(r";[^\n]*", lambda m: " " * len(m.group(0)), text)


def _block(text: str, keyword: str) -> str | None:
    """The body of the first ``(<keyword> ...)`` block (comments stripped), or None."""
    m = re.search(r"\(\s*" + re.escape(keyword) + r"\b", text, re.IGNORECASE)
    if m is None:
        return None
    depth = 0
    for i in range(m.start(), len(text)):
        if text[i] == "(":
            depth += 1
        elif text[i] == ")":
            depth -= 1
            if depth == 0:
                return text[m.end() : i]
    return text[m.end() :]


def action_spellings(text: str) -> dict[str, str]:
    """Lowercased action name -> the name as the file spells it at its ``(:action`` line."""
    code = strip_comments(text)
    found = re.finditer(r"\(\s*:action\s+" + _NAME, code, re.IGNORECASE)
    return {m.group(1).lower(): m.group(1) for m in found}


def predicate_spellings(text: str) -> dict[str, str]:
    """Lowercased predicate name -> the name as the file's ``(:predicates`` block spells it."""
    body = _block(strip_comments(text), ":predicates")
    if body is None:
        return {}
    return {m.group(1).lower(): m.group(1) for m in re.finditer(r"\(\s*" + _NAME, body)}


def requirements(text: str) -> tuple[str, ...]:
    """The requirement flags listed in the file's ``(:requirements`` block, lowercased."""
    body = _block(strip_comments(text), ":requirements")
    if body is None:
        return ()
    return tuple(flag.lower() for flag in re.findall(r":[A-Za-z0-9_-]+", body))


def diagnose(text: str) -> str | None:
    """A plain-words cause for a file the reader rejected, when one of the common mistakes is
    visible in the text; None otherwise (the reader's own message is then the cause)."""
    code = strip_comments(text)
    depth = 0
    for lineno, line in enumerate(code.splitlines(), start=1):
        for ch in line:
            depth += ch == "("
            depth -= ch == ")"
            if depth < 0:
                return f"line {lineno}: unbalanced parenthesis (a ')' closes nothing)"
    if depth > 0:
        return f"unbalanced parenthesis ({depth} '(' never closed)"
    unknown = [r for r in requirements(text) if r not in PDDL_REQUIREMENTS]
    if unknown:
        return f"unknown requirement {', '.join(unknown)} (PDDL knows {sorted(PDDL_REQUIREMENTS)})"
    return None
