# RecyGlide firmware package: pure logic modules plus hardware layers (hal_*).
