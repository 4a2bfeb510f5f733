"""The solver comparison (``formqp compare``) and the IPOPT baselines; the library never
imports it.

Imports flow one way: ``config`` → ``cases`` → ``residuals`` → ``rows`` (a posed case,
a result row) → ``methods`` (the registry: QP backends, closed form, full problem) →
``runner``; ``obstacle_compare`` for the scenarios that are not one QP; ``stats`` →
``plots`` → ``document`` → ``report``; ``cli`` on top.
"""
