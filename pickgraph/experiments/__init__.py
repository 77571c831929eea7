"""The research harness behind ``pickgraph experiment``: the paper's experiments, trained, evaluated
and reported beside the paper's values.

``configuration`` defines each experiment, ``paper`` holds the paper's values, ``specs`` and
``store`` key and keep its models and evaluations, ``runner`` trains and evaluates what is missing,
``report`` and ``plots`` write its tables and figures, ``command`` is the CLI.
"""
