//! The built-in scenarios of docs/model.md §4, embedded from `scenarios/*.toml`.

macro_rules! builtins {
    ($($name:literal),* $(,)?) => {
        /// Names accepted by [`get`] and `sprout list`.
        pub const NAMES: &[&str] = &[$($name),*];

        /// The TOML text of a built-in scenario.
        pub fn get(name: &str) -> Option<&'static str> {
            match name {
                $($name => Some(include_str!(concat!("../../scenarios/", $name, ".toml"))),)*
                _ => None,
            }
        }
    };
}

builtins!(
    "point-stabilization",
    "obstacle-avoidance",
    "obstacle-avoidance-high",
    "tracking",
    "tracking-unconstrained",
    "jacobian",
    "jacobian-unconstrained",
    "robustness",
    "two-section-around",
    "three-section-tracking",
    "cluttered",
    "two-section-cluttered",
    "tracking-camera",
    "obstacle-camera",
);
