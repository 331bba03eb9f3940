//! Exact Riemann solver for the 1D Euler equations of an ideal gas (Toro 2009, chapter 4).
//!
//! The star pressure solves f_L(p) + f_R(p) + (u_R − u_L) = 0 (Toro eq. 4.5), with f_K the
//! shock (eq. 4.6) or rarefaction (eq. 4.7) branch; Newton–Raphson from the two-rarefaction
//! guess (eq. 4.46), kept positive. The solution is sampled at ξ = x/t (Toro §4.5).

/// A primitive state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Density.
    pub density: f64,
    /// Velocity.
    pub velocity: f64,
    /// Pressure.
    pub pressure: f64,
}

/// The solved problem.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Riemann {
    /// Left state.
    pub left: State,
    /// Right state.
    pub right: State,
    /// Adiabatic index.
    pub gamma: f64,
    /// Star-region pressure p*.
    pub star_pressure: f64,
    /// Star-region velocity u*.
    pub star_velocity: f64,
}

impl Riemann {
    fn sound_speed(&self, s: &State) -> f64 {
        (self.gamma * s.pressure / s.density).sqrt()
    }

    /// f_K(p) and its derivative (Toro eqs. 4.6, 4.7, 4.37).
    fn f(&self, p: f64, s: &State) -> (f64, f64) {
        let g = self.gamma;
        let c = self.sound_speed(s);
        if p > s.pressure {
            let a = 2.0 / ((g + 1.0) * s.density);
            let b = (g - 1.0) / (g + 1.0) * s.pressure;
            let q = (a / (p + b)).sqrt();
            ((p - s.pressure) * q, q * (1.0 - 0.5 * (p - s.pressure) / (b + p)))
        } else {
            let e = (g - 1.0) / (2.0 * g);
            let ratio = p / s.pressure;
            (2.0 * c / (g - 1.0) * (ratio.powf(e) - 1.0), ratio.powf(-(g + 1.0) / (2.0 * g)) / (s.density * c))
        }
    }

    /// Solves for the star state. Panics only on a vacuum-generating pair (not needed here).
    pub fn solve(left: State, right: State, gamma: f64) -> Self {
        let mut r = Riemann { left, right, gamma, star_pressure: 0.0, star_velocity: 0.0 };
        let (cl, cr) = (r.sound_speed(&left), r.sound_speed(&right));
        let du = right.velocity - left.velocity;
        assert!(2.0 / (gamma - 1.0) * (cl + cr) > du, "initial states generate vacuum");
        // Two-rarefaction guess (Toro eq. 4.46).
        let e = (gamma - 1.0) / (2.0 * gamma);
        let mut p = ((cl + cr - 0.5 * (gamma - 1.0) * du) / (cl / left.pressure.powf(e) + cr / right.pressure.powf(e)))
            .powf(1.0 / e);
        for _ in 0..100 {
            let (fl, dl) = r.f(p, &left);
            let (fr, dr) = r.f(p, &right);
            let next = (p - (fl + fr + du) / (dl + dr)).max(1e-14 * p);
            let change = 2.0 * (next - p).abs() / (next + p);
            p = next;
            if change < 1e-14 {
                break;
            }
        }
        let (fl, _) = r.f(p, &left);
        let (fr, _) = r.f(p, &right);
        r.star_pressure = p;
        r.star_velocity = 0.5 * (left.velocity + right.velocity) + 0.5 * (fr - fl);
        r
    }

    /// Density in the star region next to side `s` (Toro eqs. 4.50, 4.53, 4.60).
    fn star_density(&self, s: &State) -> f64 {
        let g = self.gamma;
        let ratio = self.star_pressure / s.pressure;
        if self.star_pressure > s.pressure {
            let k = (g - 1.0) / (g + 1.0);
            s.density * (ratio + k) / (ratio * k + 1.0)
        } else {
            s.density * ratio.powf(1.0 / g)
        }
    }

    /// Star densities (left of the contact, right of the contact).
    pub fn star_densities(&self) -> (f64, f64) {
        (self.star_density(&self.left), self.star_density(&self.right))
    }

    /// The state at similarity coordinate ξ = (x − x₀)/t (Toro §4.5.1–4.5.2).
    pub fn sample(&self, xi: f64) -> State {
        let g = self.gamma;
        let (ps, us) = (self.star_pressure, self.star_velocity);
        // Mirror the right side onto the left so one code path samples both.
        let (side, sign) = if xi <= us { (self.left, 1.0) } else { (self.right, -1.0) };
        let xi_m = sign * xi;
        let u_side = sign * side.velocity;
        let u_star = sign * us;
        let c = self.sound_speed(&side);
        let star = State { density: self.star_density(&side), velocity: us, pressure: ps };
        if ps > side.pressure {
            // Shock, speed from Toro eq. 4.52.
            let speed = u_side - c * ((g + 1.0) / (2.0 * g) * ps / side.pressure + (g - 1.0) / (2.0 * g)).sqrt();
            if xi_m <= speed {
                side
            } else {
                star
            }
        } else {
            let head = u_side - c;
            let c_star = c * (ps / side.pressure).powf((g - 1.0) / (2.0 * g));
            let tail = u_star - c_star;
            if xi_m <= head {
                side
            } else if xi_m >= tail {
                star
            } else {
                // Inside the fan (Toro eq. 4.56).
                let k = 2.0 / (g + 1.0) + (g - 1.0) / ((g + 1.0) * c) * (u_side - xi_m);
                State {
                    density: side.density * k.powf(2.0 / (g - 1.0)),
                    velocity: sign * 2.0 / (g + 1.0) * (c + (g - 1.0) / 2.0 * u_side + xi_m),
                    pressure: side.pressure * k.powf(2.0 * g / (g - 1.0)),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(density: f64, velocity: f64, pressure: f64) -> State {
        State { density, velocity, pressure }
    }

    #[test]
    fn star_states_match_toro_table_4_2() {
        // Toro (2009), Table 4.2 (γ = 1.4), published to 5–6 significant digits.
        let cases = [
            (state(1.0, 0.0, 1.0), state(0.125, 0.0, 0.1), 0.30313, 0.92745, 0.42632, 0.26557),
            (state(1.0, -2.0, 0.4), state(1.0, 2.0, 0.4), 0.00189, 0.0, 0.02185, 0.02185),
            (state(1.0, 0.0, 1000.0), state(1.0, 0.0, 0.01), 460.894, 19.5975, 0.57506, 5.99924),
            (state(1.0, 0.0, 0.01), state(1.0, 0.0, 100.0), 46.0950, -6.19633, 5.99242, 0.57511),
            (state(5.99924, 19.5975, 460.894), state(5.99242, -6.19633, 46.0950), 1691.64, 8.68975, 14.2823, 31.0426),
        ];
        for (k, (l, r, p, u, rl, rr)) in cases.into_iter().enumerate() {
            let s = Riemann::solve(l, r, 1.4);
            let (dl, dr) = s.star_densities();
            let close = |a: f64, b: f64, what: &str| {
                let tol = 5e-5 * b.abs().max(1e-3);
                assert!((a - b).abs() <= tol.max(5e-6), "test {}: {what} = {a}, Toro {b}", k + 1);
            };
            close(s.star_pressure, p, "p*");
            close(s.star_velocity, u, "u*");
            close(dl, rl, "rho*L");
            close(dr, rr, "rho*R");
        }
    }

    #[test]
    fn sod_solution_is_continuous_through_the_rarefaction_and_has_the_right_waves() {
        let s = Riemann::solve(state(1.0, 0.0, 1.0), state(0.125, 0.0, 0.1), 1.4);
        // Far left and right are the initial states; star states on either side of the contact.
        assert_eq!(s.sample(-5.0), s.left);
        assert_eq!(s.sample(5.0), s.right);
        let (dl, dr) = s.star_densities();
        assert!((s.sample(s.star_velocity - 1e-9).density - dl).abs() < 1e-12);
        assert!((s.sample(s.star_velocity + 1e-9).density - dr).abs() < 1e-12);
        // Rarefaction head at −c_L = −1.1832 and continuous inside.
        let c = (1.4f64).sqrt();
        assert!((s.sample(-c - 1e-9).density - 1.0).abs() < 1e-9);
        assert!((s.sample(-c + 1e-6).density - 1.0).abs() < 1e-5);
        // Shock speed of Sod's problem: 1.7522.
        let shock = 1.75216;
        assert!((s.sample(shock - 1e-3).density - dr).abs() < 1e-12);
        assert_eq!(s.sample(shock + 1e-3).density, 0.125);
    }
}
