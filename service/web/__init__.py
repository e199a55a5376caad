"""The browser UI of the service: static pages under ``/`` and two read-only JSON routes.

``create_app`` includes :func:`web_router`; everything the pages need is in
``service/web/static/`` (no CDN: the charting library, uPlot, ships as a file there).
"""
from service.web.router import web_router

__all__ = ["web_router"]
