"""The ego's attention in a prediction (the paper's Fig. 5, ``tofg-model attention``): the weights read from
a model, the sample of a checkpoint they are read on, and their picture."""
