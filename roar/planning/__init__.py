"""Knowledge-level (PKS-style) planning for the salad scenario, with object replacement through ROAR.

``language`` parses the PKS notation of the seed's Figure 3.6 into the typed
model of ``model``; ``search`` grounds and plans over a knowledge state
(known-true and known-false facts, unknown is neither); ``execute`` runs a
plan step by step; ``pddl`` compiles to classical PDDL for an external
check; ``affordances`` maps planning predicates to ROAR's (action, role)
cells; ``monitor`` replaces missing objects through the REST API.
"""
