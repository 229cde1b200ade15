//! Conversions from the file's sections to the parameter types of the
//! control library (SI units).
