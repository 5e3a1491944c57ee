"""The live view: a small ASGI app that shows a session folder (and, in-process, the runner's events) in a browser.

Import `labrig.live.server` only when serving: it needs the optional `.[live]` extra (uvicorn, Starlette, plotly).
"""
