"""Adapters of the planner's ports (:mod:`roar.planning.ports`): the database, the REST API, memory."""
