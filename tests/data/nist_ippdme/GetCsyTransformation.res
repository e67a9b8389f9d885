00001 &
\\
00001 %
\\
00010 &
\\
00010 # GetCsyTransformation(1,2,3,4,5,6)
\\
00010 %
\\
00020 &
\\
00020 # GetCsyTransformation(1,2,3,4,5,6)
\\
00020 %
\\
00030 &
\\
00030 # GetCsyTransformation(1,2,3,4,5,6)
\\
00030 %
\\
00040 &
\\
00040 # GetCsyTransformation(1,2,3,4,5,6)
\\
00040 %
\\
00050 &
\\
00050 # GetCsyTransformation(1,2,3,4,5,6)
\\
00050 %
\\
00060 &
\\
00060 # GetCsyTransformation(1,2,3,4,5,6)
\\
00060 %
\\
09999 &
\\
09999 %
\\
:
:
