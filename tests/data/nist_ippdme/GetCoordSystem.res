00001 &
\\
00001 %
\\
00005 &
\\
00005 %
\\
00010 &
\\
00010 # CoordSystem(MachineCsy)
\\
00010 %
\\
00015 &
\\
00015 %
\\
00020 &
\\
00020 # CoordSystem(MoveableMachineCsy)
\\
00020 %
\\
00025 &
\\
00025 %
\\
00030 &
\\
00030 # CoordSystem(MultipleArmCsy)
\\
00030 %
\\
00035 &
\\
00035 %
\\
00040 &
\\
00040 # CoordSystem(PartCsy)
\\
00040 %
\\
09999 &
\\
09999 %
\\
:
:
