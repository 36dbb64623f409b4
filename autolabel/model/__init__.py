"""M²-Track and M-Vanilla networks, their inputs, losses and configs."""
