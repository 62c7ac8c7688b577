"""What runs inside a policy worker's interpreter (:mod:`fte.env.remote`): the wire format and
the loaders. These files import only the standard library, numpy and the policy's own packages,
never fte: they are run by path in another environment."""
