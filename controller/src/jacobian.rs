//! Jacobian baseline `u = sat(Jᵀ K (p_ref − p))` (report §3.3.8).
