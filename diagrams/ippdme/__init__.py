"""I++ DME 1.4 interface of the micro-CMM: CMM software drives the simulated machine over TCP.

``protocol``: the pure codec (lines -> tag, command, arguments; replies, events
and errors -> lines; the error table; the Tool property tree; coordinate systems).
``server``: ``DmeSession`` (I++ commands -> executor commands on the
``CommandQueue``, their ``CommandEvent`` records -> replies) and ``DmeServer``
(the TCP listener, one session at a time), over the
machine of ``diagrams/live_machine.py`` (the job diagram on one simulator thread). ``microcmm serve`` starts it
(``diagrams/cli/serve.py``). ``replay``: the NIST test-suite replay (``microcmm serve
--selftest``) and a line client; ``bench``: ``benchmarks()`` for ``microcmm bench``.
What is supported, units, frames, error codes:
``diagrams/ippdme/README.md``.
"""
