"""The run lifecycle in one place: states and the transitions the table allows
(``states``), operator actions and their precedence (``actions``), what a transition changes on
the run (``transitions``, pure), and the use cases that change a run, each one transaction with
its state event and audit row (``operations``).

Import the submodules you need; this package imports nothing itself, so ``service.store`` can
use ``service.runs.states`` without a cycle.
"""
