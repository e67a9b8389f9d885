00001 &
\\
00001 %
\\
00005 &
\\
00005 %
\\
00007 &
\\
00007 %
\\
00010 &
\\
00010 # "PtMeasPar","Property"
\\
00010 # "GoToPar", "Property"
\\
00010 %
\\
00020 &
\\
00020 # "PtMeasPar","Property"
\\
00020 # "GoToPar", "Property"
\\
00020 %
\\
00030 &
\\
00030 # "Speed", "Property"
\\
00030 # "Speed", "Number"
\\
00030 # "Accel", "Property"
\\
00030 # "Accel", "Number"
\\
00030 %
\\
09999 &
\\
09999 %
\\
:
:
