"""The training optimizer and its learning-rate schedule (paper section 3.5, Eq. 10).

Adam at a constant rate is the paper's; the cosine and exponential schedules
and the decoupled weight decay (AdamW) are this package's options, each off by
default.
"""

import keras

from cha_tf.choices import LR_SCHEDULES

__all__ = ["LR_SCHEDULES", "learning_rate_schedule", "adam_optimizer"]


def learning_rate_schedule(lr, schedule="constant", decay_steps=0, final_lr=0.0,
                           decay_rate=0.95):
    """Adam's learning rate at optimizer step ``t``: a float or a Keras schedule.

    ``constant``: ``lr`` throughout (the paper, Sec. 4: 5e-5). ``cosine``: from
    ``lr`` down to ``final_lr`` along half a cosine over ``decay_steps`` steps,
    then ``final_lr``. ``exponential``: ``lr * decay_rate ** (t / decay_steps)``
    (the smooth form of the seq2seq baselines' "x0.95 every N steps").
    ``t`` is the optimizer's own step count, which checkpoints keep, so a
    resumed run continues the schedule where it stopped; a warm start
    (fresh optimizer) starts it again at ``lr``.
    """
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"unknown learning-rate schedule {schedule!r}; expected one of "
                         f"{', '.join(LR_SCHEDULES)}")
    if not lr > 0:
        raise ValueError(f"the learning rate must be > 0, got {lr}")
    if schedule == "constant":
        return float(lr)
    if decay_steps < 1:
        raise ValueError(f"the {schedule} schedule needs decay_steps >= 1, got {decay_steps}")
    if schedule == "cosine":
        if not 0 <= final_lr <= lr:
            raise ValueError(f"the cosine schedule's final learning rate must be in [0, {lr}], "
                             f"got {final_lr}")
        return keras.optimizers.schedules.CosineDecay(float(lr), int(decay_steps),
                                                      alpha=float(final_lr) / float(lr))
    if not 0 < decay_rate <= 1:
        raise ValueError(f"the exponential schedule's decay rate must be in (0, 1], "
                         f"got {decay_rate}")
    return keras.optimizers.schedules.ExponentialDecay(float(lr), int(decay_steps),
                                                       float(decay_rate))


def adam_optimizer(model, learning_rate=5e-5, weight_decay=0.0):
    """The training optimizer of ``model``'s trainable variables, built.

    ``weight_decay`` 0: Adam, the paper's (Sec. 3.5). Above 0: AdamW, Adam plus a
    decoupled decay ``w <- w - learning_rate * weight_decay * w`` before each
    step (Loshchilov & Hutter, ICLR 2019), unlike Eq. 10's L2 term, whose
    gradient Adam rescales with the data's. It shrinks the weights of Eq. 10's
    term (``model.l2_weights()``: the kernels); the rest are not decayed. The
    decay follows a learning-rate schedule's current value.
    """
    weight_decay = float(weight_decay)
    if not weight_decay >= 0:
        raise ValueError(f"weight_decay must be >= 0, got {weight_decay}")
    variables = model.trainable_variables
    if weight_decay == 0:
        optimizer = keras.optimizers.Adam(learning_rate=learning_rate)
    else:
        optimizer = keras.optimizers.AdamW(learning_rate=learning_rate,
                                           weight_decay=weight_decay)
        decayed_ids = {id(w) for w in model.l2_weights()}
        optimizer.exclude_from_weight_decay(
            var_list=[w for w in variables if id(w) not in decayed_ids])
    optimizer.build(variables)
    return optimizer
