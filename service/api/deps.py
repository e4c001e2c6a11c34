"""``Annotated[..., Depends(...)]`` aliases the routes declare (STYLE 7)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from service.api.auth import Admin, Caller, Engineer, Operator, PolicyAdmin, Principal, Viewer
from service.api.services import Services
from service.store import Repository


async def get_services(request: Request) -> Services:
    services: Services = request.app.state.services
    return services


async def get_repo(request: Request) -> Repository:
    services: Services = request.app.state.services
    return services.repo


ServicesDep = Annotated[Services, Depends(get_services)]
RepoDep = Annotated[Repository, Depends(get_repo)]

__all__ = [
    "Admin",
    "Caller",
    "Engineer",
    "Operator",
    "PolicyAdmin",
    "Principal",
    "RepoDep",
    "ServicesDep",
    "Viewer",
]
