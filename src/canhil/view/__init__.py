"""The live view: a browser panel on a running loop (``--view [HOST:]PORT``) or a replayed log.

Three parts, each where it disturbs the loop least:

- the **tap** (:mod:`canhil.view.tap`), inside the vehicle ECU's process: a clock event every 10 ms of emulated
  time that reads what the ECU already keeps (plant outputs, its counters, the bus monitor) into one small
  row, and hands batches of rows to the server through a non-blocking pipe whose backlog is bounded (a slow
  server loses rows, it never slows the loop). Controls come back on a second pipe and are applied there, at
  the emulated time the tap runs;
- the **server** (:mod:`canhil.view.server`), a process of its own (aiohttp): it keeps bounded, decimated
  series (:mod:`canhil.view.store`), serves the page and answers ``/api/summary`` and ``/api/series``;
- the **page** (``static/``): plain HTML and JavaScript with a vendored copy of uPlot, so it needs no network.

:mod:`canhil.view.link` starts the server and holds the two pipes; :mod:`canhil.view.replay` plays a log
through the same server.
"""
