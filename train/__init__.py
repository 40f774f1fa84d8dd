"""Co-training of the TANDEM3D explorer (PPO) and discriminator (imported as ``tandem3d_ms.train``)."""
