"""What is trained: a problem scores a population of parameter vectors (``problem``), over a
parameter space (``params``), by closed-loop rollouts on the simulator (``rollout``) and a
fitness (``fitness``); ``gym_problem`` scores controllers on Gymnasium environments and
``evotorch_problem`` hands a problem to EvoTorch."""
