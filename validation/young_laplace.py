"""The sessile drop of the Young–Laplace equation, the reference for drops on a floor under gravity.

2D (a liquid ridge per unit depth) and axisymmetric 3D profiles, from the apex along the arc length s
[m], y measured down from the apex, φ the tangent's angle to the horizontal:

    dx/ds = cos φ,   dy/ds = sin φ,   dφ/ds = 1/b + (ρ g / k) y − (d − 2) sin φ / x   (d = 3: axisymmetric)

(k κ = Δp(y): the Laplace pressure at the apex, 2k/b in 3D and k/b in 2D, grows hydrostatically with
depth). The profile ends at the support where φ = θ (the contact angle, measured inside the liquid);
its height h = y(θ), base half-width a = x(θ), and its area 2 ∫ x dy (2D) or volume π ∫ x² dy (3D).
:func:`sessile_drop` shoots on the apex radius b for a given area/volume.
"""
from __future__ import annotations

import math

from scipy.integrate import solve_ivp
from scipy.optimize import brentq


def profile(b: float, theta_deg: float, rho_g_over_k: float, dim: int = 2) -> dict:
    """The profile of apex radius b [m] down to the contact angle θ [degrees]: dict with h, a [m] and
    ``size`` (area [m²] in 2D, volume [m³] in 3D)."""
    th = math.radians(theta_deg)
    q = rho_g_over_k

    def rhs(s, u):
        x, y, phi, A = u
        curv = 1.0 / b + q * y
        if dim == 3:
            curv = 2.0 / b + q * y - (math.sin(phi) / x if x > 1e-12 * b else 1.0 / b)
        dA = (2.0 * x if dim == 2 else math.pi * x * x) * math.sin(phi)
        return [math.cos(phi), math.sin(phi), curv, dA]

    def hit(s, u):
        return u[2] - th
    hit.terminal = True
    hit.direction = 1
    sol = solve_ivp(rhs, (0.0, 50.0 * b), [0.0, 0.0, 0.0, 0.0], events=hit, rtol=1e-10, atol=1e-14 * b,
                    max_step=b / 50)
    if not sol.t_events[0].size:
        raise ValueError(f"the profile of apex radius {b} m never reaches {theta_deg}°")
    x, y, _phi, A = sol.y_events[0][0]
    return {"h": float(y), "a": float(x), "size": float(A), "b": b}


def sessile_drop(size: float, theta_deg: float, rho: float, g: float, k: float, dim: int = 2) -> dict:
    """The Young–Laplace drop of area (2D) / volume (3D) ``size`` at contact angle θ [degrees] on a
    floor, density ρ [kg/m³], gravity g [m/s²], surface tension k [N/m]: dict with h, a [m], b."""
    q = rho * g / k
    R0 = (size / (math.pi / 2 if dim == 2 else 2 * math.pi / 3)) ** (1.0 / dim)   # the 90° cap's radius

    def f(lb):
        return math.log(profile(math.exp(lb), theta_deg, q, dim)["size"] / size)
    lb = brentq(f, math.log(R0 / 20), math.log(R0 * 200), xtol=1e-12)
    return profile(math.exp(lb), theta_deg, q, dim)


if __name__ == "__main__":
    # issue 11's user drop: 83 mm³ of water (0.072 N/m) on a floor
    for th in (90.0, 150.0):
        r = sessile_drop(83e-9, th, 1000.0, 9.81, 0.072, dim=3)
        print(f"{th:.0f}°: h {r['h'] * 1e3:.2f} mm, base radius {r['a'] * 1e3:.2f} mm")
