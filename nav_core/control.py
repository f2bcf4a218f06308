"""The paper's feedback law: linear speed u_i and turn rate w_i from Phi_i and its derivatives.

Owns the control formulas of the spec ("Control"), as pure vectorised functions over the rows of
controlled agents, and the kinematics integration (exact arcs for constant u, w over a step).
Nothing here searches neighbours or evaluates Phi: the engine passes P_i, dPhi_i/dt, grad and its
time derivative in.
"""

from __future__ import annotations

import numpy as np


def sgn(x: np.ndarray) -> np.ndarray:
    """sgn with sgn(0) = +1 (spec convention)."""
    return np.where(x >= 0.0, 1.0, -1.0)


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def heading_vector(heading: np.ndarray) -> np.ndarray:
    """J_i = [cos phi_i, sin phi_i]."""
    return np.column_stack([np.cos(heading), np.sin(heading)])


def reference_speed(distance_to_target: np.ndarray, desired_speed: np.ndarray,
                    arrival_radius: np.ndarray) -> np.ndarray:
    """U_i = u_di outside d_i, u_di |q_i - q_di| / d_i inside."""
    return np.where(distance_to_target > arrival_radius, desired_speed,
                    desired_speed * distance_to_target / arrival_radius)


def speed_law(P: np.ndarray, phi_dot_others: np.ndarray, U: np.ndarray, eps: float) -> np.ndarray:
    """u_i = -s_i U_i            if dPhi_i/dt <= U_i (|P_i| - eps)
             -(dPhi_i/dt + eps U_i) / P_i  otherwise.
    With P_i = 0 in the second branch the law asks for unbounded speed: returned as -inf * s_i
    (the engine's speed limit then binds)."""
    s = sgn(P)                                                   # s_i = sgn(P_i)
    first = phi_dot_others <= U * (np.abs(P) - eps)
    demand = -(phi_dot_others + eps * U)                         # = P_i u_i
    with np.errstate(divide="ignore", invalid="ignore"):
        second = np.where(P != 0.0, demand / np.where(P != 0.0, P, 1.0), -s * np.inf)
    return np.where(first, -s * U, second)


def nonholonomic_heading(grad: np.ndarray, position: np.ndarray, target: np.ndarray,
                         target_heading: np.ndarray, forward_only: np.ndarray) -> np.ndarray:
    """phi_nh = atan2(sgn(p_i) dPhi/dy, sgn(p_i) dPhi/dx), p_i = [cos phi_di, sin phi_di].(q_i - q_di).

    Forward-only (aircraft) rows use the descent direction atan2(-dPhi/dy, -dPhi/dx), so that the
    law's speed stays positive when the heading is aligned."""
    p = np.cos(target_heading) * (position[:, 0] - target[:, 0]) + np.sin(target_heading) * (position[:, 1] - target[:, 1])
    sign = np.where(forward_only, -1.0, sgn(p))
    return np.arctan2(sign * grad[:, 1], sign * grad[:, 0])


def heading_rate(grad: np.ndarray, grad_dot: np.ndarray) -> np.ndarray:
    """phi_nh_dot = d/dt atan2(g_y, g_x) = (g_x g_y' - g_y g_x') / |g|^2 (the sign factor cancels)."""
    norm2 = grad[:, 0] ** 2 + grad[:, 1] ** 2
    cross = grad[:, 0] * grad_dot[:, 1] - grad[:, 1] * grad_dot[:, 0]
    return np.divide(cross, norm2, out=np.zeros_like(norm2), where=norm2 > 0.0)


def turn_law(heading: np.ndarray, phi_nh: np.ndarray, phi_nh_dot: np.ndarray, k_phi: float,
             eps_omega: float) -> np.ndarray:
    """e = wrap(phi_i - phi_nh), M_i = phi_nh_dot e, Omega_i = -k_phi e + phi_nh_dot;
    w_i = 0 if M_i > eps_w;  Omega_i (1 - M_i/eps_w)^4 if 0 <= M_i <= eps_w;  Omega_i if M_i < 0."""
    e = wrap_angle(heading - phi_nh)
    M = phi_nh_dot * e
    omega = -k_phi * e + phi_nh_dot
    blend = (1.0 - np.clip(M, 0.0, eps_omega) / eps_omega) ** 4
    return np.where(M > eps_omega, 0.0, np.where(M >= 0.0, omega * blend, omega))


def integrate(position: np.ndarray, heading: np.ndarray, u: np.ndarray, w: np.ndarray,
              dt: float, J: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact unicycle motion for constant (u, w) over dt: x' = u cos phi, y' = u sin phi, phi' = w.

    J: [cos phi, sin phi] of ``heading`` when the caller has it already."""
    cos0, sin0 = (np.cos(heading), np.sin(heading)) if J is None else (J[:, 0], J[:, 1])
    new_heading = heading + w * dt
    straight = np.abs(w * dt) < 1e-9
    radius = u / np.where(straight, 1.0, w)                       # u / w on the arcs
    dx = np.where(straight, u * cos0 * dt, radius * (np.sin(new_heading) - sin0))
    dy = np.where(straight, u * sin0 * dt, -radius * (np.cos(new_heading) - cos0))
    return position + np.column_stack([dx, dy]), wrap_angle(new_heading)
