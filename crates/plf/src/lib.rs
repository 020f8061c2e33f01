//! Passenger load factor prediction (under construction).
