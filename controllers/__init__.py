"""Controllers: the Reactive Controller Framework (RCF) of the seed paper in CasADi.

Built from a robot description passed as data (duck typed like ``hyq_cosim.description``), so this
package imports nothing of ``hyq_cosim``.
"""
