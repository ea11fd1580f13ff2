"""IMU drivers: the serial/CAN bridge protocol, the ADIS16255, SCA3000 and HMC5843 chips, the
sample decoder and the bridge clock fit."""
