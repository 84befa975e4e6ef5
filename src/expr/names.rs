//! The variables of a problem: time, coordinates, the solution and its gradient.
//!
//! In one to three dimensions the coordinates are `x, y, z` and the gradient components
//! `rho_x, rho_y, rho_z`; in any dimension `x1 … xn` and `rho_x1 … rho_xn` also work (and are
//! the only names above three dimensions). Expressions are stored with the canonical name of
//! each variable (the first form that applies), so `x1` and `x` are the same variable.

use crate::fields::MAX_DIM;

/// What a variable stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Slot {
    /// Time t.
    T,
    /// Coordinate of axis d (0-based).
    X(usize),
    /// The reconstructed solution \[ρ\].
    Rho,
    /// Component d (0-based) of ∇\[ρ\].
    Grad(usize),
}

/// Canonical name of coordinate `d` in dimension `dim`.
pub fn coord_name(d: usize, dim: usize) -> String {
    if dim <= 3 {
        ["x", "y", "z"][d].to_string()
    } else {
        format!("x{}", d + 1)
    }
}

/// Canonical name of gradient component `d` in dimension `dim`.
pub fn grad_name(d: usize, dim: usize) -> String {
    format!("rho_{}", coord_name(d, dim))
}

/// Canonical name of a slot.
pub fn slot_name(slot: Slot, dim: usize) -> String {
    match slot {
        Slot::T => "t".into(),
        Slot::X(d) => coord_name(d, dim),
        Slot::Rho => "rho".into(),
        Slot::Grad(d) => grad_name(d, dim),
    }
}

fn axis_of(name: &str, dim: usize) -> Option<usize> {
    if dim <= 3 {
        if let Some(d) = ["x", "y", "z"].iter().position(|&c| c == name) {
            return (d < dim).then_some(d);
        }
    }
    let k: usize = name.strip_prefix('x')?.parse().ok()?;
    // "x01" is not "x1".
    if name[1..].starts_with('0') {
        return None;
    }
    (1..=dim).contains(&k).then(|| k - 1)
}

/// The slot a name denotes in dimension `dim`, if any.
pub fn slot_of(name: &str, dim: usize) -> Option<Slot> {
    match name {
        "t" => Some(Slot::T),
        "rho" => Some(Slot::Rho),
        _ => {
            if let Some(c) = name.strip_prefix("rho_") {
                axis_of(c, dim).map(Slot::Grad)
            } else {
                axis_of(name, dim).map(Slot::X)
            }
        }
    }
}

/// True if `name` denotes a coordinate or gradient component in some dimension up to
/// [`MAX_DIM`] (used to explain "rho_y in a 1-D problem" better than "unknown name").
pub fn is_variable_in_some_dimension(name: &str) -> bool {
    slot_of(name, MAX_DIM).is_some() || slot_of(name, 3).is_some()
}

/// The canonical names of the given slots, in order t, coordinates, rho, gradient.
pub fn names(dim: usize, t: bool, x: bool, rho: bool) -> Vec<String> {
    let mut v = Vec::new();
    if t {
        v.push("t".to_string());
    }
    if x {
        v.extend((0..dim).map(|d| coord_name(d, dim)));
    }
    if rho {
        v.push("rho".into());
        v.extend((0..dim).map(|d| grad_name(d, dim)));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_aliases() {
        assert_eq!(slot_of("x", 1), Some(Slot::X(0)));
        assert_eq!(slot_of("x1", 1), Some(Slot::X(0)));
        assert_eq!(slot_of("y", 1), None);
        assert_eq!(slot_of("rho_y", 2), Some(Slot::Grad(1)));
        assert_eq!(slot_of("rho_x2", 2), Some(Slot::Grad(1)));
        assert_eq!(slot_of("rho_x3", 2), None);
        assert_eq!(slot_of("x01", 2), None);
        assert_eq!(slot_of("y", 4), None);
        assert_eq!(slot_of("x4", 4), Some(Slot::X(3)));
        assert_eq!(slot_name(Slot::Grad(3), 4), "rho_x4");
        assert!(is_variable_in_some_dimension("rho_z"));
        assert!(!is_variable_in_some_dimension("w"));
        assert_eq!(names(2, true, true, true), ["t", "x", "y", "rho", "rho_x", "rho_y"]);
    }
}
