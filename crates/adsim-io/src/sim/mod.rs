//! The run simulator: scenarios of the experiment, recorded as a real run would be.
pub mod trajectory;
