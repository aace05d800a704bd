pub mod multibody;
