"""ROAR's HTTP interface: FastAPI app (``create_app``), one router per resource under ``/v1``."""

from roar.api.app import create_app

__all__ = ["create_app"]
