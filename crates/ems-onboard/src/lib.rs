//! Onboard controller (under construction).
