"""The kick-start losses of BAT, exactly as the paper's equations (5)-(7) define them.

    L_o = KL(pi(.|s) || pi_s(.|s)) + |V(s) - V_s(s)|                                     on clean states s
    L_p = KL(pi^T(.|s) || pi_s(.|s_hat)) + max(|V(s) - V_s(s_hat)| - alpha |V(s)|, 0)      on perturbed s_hat
    L   = L_o + beta L_p

pi, V: the original agent (the teacher, frozen); pi_s, V_s: the student being kick-started; pi^T: the teacher's
softmax at temperature T (``policy_probs``). KL(p || q) = sum_a p(a) (log p(a) - log q(a)). Each term is averaged
over the samples of a batch.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from core.constants import BAT_ALPHA, BAT_BETA, BAT_TEMPERATURE
from core.errors import Refused


def kl_divergence(
    teacher_logits: torch.Tensor, student_logits: torch.Tensor, *, temperature: float = 1.0
) -> torch.Tensor:
    """(N,) KL(pi_teacher^T || pi_student) per sample (student at temperature 1)."""
    if temperature <= 0:
        raise Refused(f"temperature must be positive, got {temperature}")
    teacher_log = F.log_softmax(teacher_logits.float() / temperature, dim=-1)
    student_log = F.log_softmax(student_logits.float(), dim=-1)
    return (teacher_log.exp() * (teacher_log - student_log)).sum(-1)


def clean_loss(teacher_logits, teacher_values, student_logits, student_values) -> torch.Tensor:
    """L_o (scalar): KL(pi(.|s) || pi_s(.|s)) + |V(s) - V_s(s)|, averaged over the batch."""
    kl = kl_divergence(teacher_logits, student_logits)
    return (kl + (teacher_values.float() - student_values.float()).abs()).mean()


def perturbed_loss(
    teacher_logits, teacher_values, student_logits_hat, student_values_hat, *, temperature: float = BAT_TEMPERATURE,
    alpha: float = BAT_ALPHA,
) -> torch.Tensor:
    """L_p (scalar): KL(pi^T(.|s) || pi_s(.|s_hat)) + max(|V(s) - V_s(s_hat)| - alpha |V(s)|, 0), batch mean."""
    if alpha < 0:
        raise Refused(f"alpha must be non-negative, got {alpha}")
    kl = kl_divergence(teacher_logits, student_logits_hat, temperature=temperature)
    teacher_values = teacher_values.float()
    slack = (teacher_values - student_values_hat.float()).abs() - alpha * teacher_values.abs()
    return (kl + slack.clamp(min=0.0)).mean()


def kickstart_loss(
    teacher_logits, teacher_values, student_logits, student_values, student_logits_hat, student_values_hat, *,
    temperature: float = BAT_TEMPERATURE, alpha: float = BAT_ALPHA, beta: float = BAT_BETA,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L, L_o, L_p) with L = L_o + beta L_p."""
    l_o = clean_loss(teacher_logits, teacher_values, student_logits, student_values)
    l_p = perturbed_loss(teacher_logits, teacher_values, student_logits_hat, student_values_hat,
                         temperature=temperature, alpha=alpha)
    return l_o + beta * l_p, l_o, l_p
