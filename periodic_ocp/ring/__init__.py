"""The ring: the problem's negative log-likelihood on a ring of N states as CasADi Functions (the
edge forms, their evaluation over the N edges, compiled or not), the block-cyclic Hessian, the
controlled Euler model, and the rings built in this process.
"""
