"""How parameters are searched: the population searches (``algorithm``: the ask-evaluate-tell
contract; ``haea``, ``simple_ea``, ``cmaes``; ``operators``, their variation operators) and
backprop through time (``bptt``)."""
