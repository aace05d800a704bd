//! detumble: robustness studies of space-robot controllers.
